r"""Compare sbi_manifold with sbi 0.27 on tasks with exact posteriors.

Both libraries see the same simulations and train ratio estimators of comparable size (a
residual MLP with 128 hidden units and 2 blocks here; sbi's ``resnet`` classifier with
``hidden_features=128, num_blocks=2``). sbi works in a Euclidean parameterisation with the prior
that matches the uniform law on the manifold:

- task (a), a direction on S^2: spherical angles (polar in [0, pi], azimuth in [-pi, pi]) with
  density sin(polar) / (4 pi);
- task (b), a rotation: Euler ZYZ angles (alpha, gamma in [-pi, pi], beta in [0, pi]) with the
  Haar density sin(beta) / (8 pi^2); and raw 4-vectors v ~ N(0, I_4), with the simulator
  seeing v / |v| (the same simulations: v is the simulated quaternion times a chi_4 radius).

Metrics, per task and method, over held-out observations: C2ST of 1000 posterior samples
(ours: Riemannian MCMC; sbi: its own MCMC, ``slice_np_vectorized``) against exact reference
samples (quaternions embedded sign-invariantly); the geodesic error of the MAP (ours: the
Riemannian MAP; sbi: its own ``map()`` after ``set_default_x``) to the exact posterior mode;
expected coverage at 0.5 / 0.8 / 0.95 of HPD regions (each method's learned ratio times the
prior, sampled by importance resampling: running sbi's MCMC for hundreds of observations is
too slow); the fraction of returned points (MAP and samples) off the manifold or outside the
prior's support; wall times of training, one MAP and 1000 samples. A last measurement times
the MAP protocol (1000 prior draws, 300 steps) on R^3 x S^3 with a small head.

What limits the rotation task (measured with NRE-B, K = 15, 10^4 simulations, on the five test
observations): not the MAP, whose point scores at least as high under the learned posterior as
the exact mode does in every case (the learned maximum itself lies 2-16 degrees off, farthest
for the observation in the tail of x, whose posterior is widest along one axis); partly the
sampler (with the exact ratio, 50 chains gave C2ST 0.519 and 200 chains 0.505); mostly the
estimator's variance: members trained with other seeds differ by as much as they err, and
averaging four members' log ratios or using K = 63 negatives cuts the KL divergence to the
exact posterior by a third (on 40 observations; 3 x 10^4 simulations did about as much).

Run (``--targets``: the rows the issue's targets are about plus sbi's NRE_A; 47 minutes wall
on a shared 2-core machine, 25 of them the training CPU of the two NRE-B ensembles)::

    .venv/bin/python benchmarks/compare_sbi.py --targets

It writes ``benchmarks/results/compare_sbi_targets.json`` and ``compare_sbi_targets.md``
(without ``--targets``: ``compare_sbi.*``); ``--quick`` runs a small smoke version and writes
``compare_sbi_quick*`` instead.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time
from pathlib import Path

import torch
from torch.distributions import Distribution, constraints

from sbi_manifold.diagnostics import c2st, expected_coverage
from sbi_manifold.distributions import (
    PowerSphericalMixture,
    ProductDistribution,
    UniformBox,
)
from sbi_manifold.inference import ManifoldNRE, ManifoldPosterior, SBIRatioEstimator
from sbi_manifold.manifolds import Euclidean, Product, Quaternion
from sbi_manifold.nn import RatioNetwork
from sbi_manifold.rotations import quaternion_multiply, quaternion_to_matrix
from simulators.toy import DirectionTask, RotationTask

RESULTS = Path(__file__).parent / "results"
LEVELS = (0.5, 0.8, 0.95)


# ---- Euclidean parameterisations for sbi -----------------------------------------------------
class AnglePrior(Distribution):
    """Angles in a box; coordinates in ``sine`` have density prop. to sin (on [0, pi]).

    Args:
        low, high: the box (k,).
        sine: indices of the coordinates with density sin(a) / 2 on [0, pi].
    """

    arg_constraints: dict = {}
    has_rsample = False

    def __init__(self, low: list[float], high: list[float], sine: list[int]) -> None:
        self.low, self.high = torch.tensor(low), torch.tensor(high)
        self.sine = sine
        super().__init__(torch.Size(), torch.Size([len(low)]), validate_args=False)

    @property
    def support(self) -> constraints.Constraint:
        return constraints.independent(constraints.interval(self.low, self.high), 1)

    @property
    def mean(self) -> torch.Tensor:
        return 0.5 * (self.low + self.high)

    @property
    def variance(self) -> torch.Tensor:
        return (self.high - self.low) ** 2 / 12

    def sample(self, sample_shape=()) -> torch.Tensor:
        shape = torch.Size(sample_shape) + self.event_shape
        u = torch.rand(shape)
        out = self.low + u * (self.high - self.low)
        for i in self.sine:
            out[..., i] = torch.arccos(1 - 2 * u[..., i])
        return out

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        inside = ((value >= self.low) & (value <= self.high)).all(-1)
        lp = -torch.log(self.high - self.low).sum() + torch.zeros(value.shape[:-1])
        for i in self.sine:
            lp = lp + torch.log(torch.sin(value[..., i]).clamp_min(1e-30) / 2) + math.log(math.pi)
        return torch.where(inside, lp, torch.full_like(lp, float("-inf")))


def sphere_to_angles(u: torch.Tensor) -> torch.Tensor:
    polar = torch.arccos(u[..., 2].clamp(-1, 1))
    return torch.stack([polar, torch.atan2(u[..., 1], u[..., 0])], -1)


def angles_to_sphere(a: torch.Tensor) -> torch.Tensor:
    s = torch.sin(a[..., 0])
    xy = [s * torch.cos(a[..., 1]), s * torch.sin(a[..., 1])]
    return torch.stack([*xy, torch.cos(a[..., 0])], -1)


def euler_to_quaternion(e: torch.Tensor) -> torch.Tensor:
    """ZYZ Euler angles (..., 3) -> unit quaternions of Rz(alpha) Ry(beta) Rz(gamma)."""
    zero = torch.zeros_like(e[..., 0])

    def rz(a):
        return torch.stack([torch.cos(a / 2), zero, zero, torch.sin(a / 2)], -1)

    ry = torch.stack([torch.cos(e[..., 1] / 2), zero, torch.sin(e[..., 1] / 2), zero], -1)
    return quaternion_multiply(quaternion_multiply(rz(e[..., 0]), ry), rz(e[..., 2]))


def quaternion_to_euler(q: torch.Tensor) -> torch.Tensor:
    r = quaternion_to_matrix(q / q.norm(dim=-1, keepdim=True))
    beta = torch.arccos(r[..., 2, 2].clamp(-1, 1))
    alpha = torch.atan2(r[..., 1, 2], r[..., 0, 2])
    gamma = torch.atan2(r[..., 2, 1], -r[..., 2, 0])
    return torch.stack([alpha, beta, gamma], -1)


def _normalise(v: torch.Tensor) -> torch.Tensor:
    return v / v.norm(dim=-1, keepdim=True)


PI = math.pi
PARAMS = {
    "spherical angles": dict(
        prior=lambda: AnglePrior([0.0, -PI], [PI, PI], sine=[0]),
        to_sbi=sphere_to_angles,
        to_manifold=angles_to_sphere,
        on_manifold=None,
    ),
    "Euler ZYZ": dict(
        prior=lambda: AnglePrior([-PI, 0.0, -PI], [PI, PI, PI], sine=[1]),
        to_sbi=quaternion_to_euler,
        to_manifold=euler_to_quaternion,
        on_manifold=None,
    ),
    # sbi trains on v ~ N(0, I_4); its ratio is queried at q * E|v| (E|v| = 1.88 for chi_4).
    "raw 4-vector": dict(
        prior=lambda: torch.distributions.MultivariateNormal(torch.zeros(4), torch.eye(4)),
        to_sbi=lambda q: 1.88 * q,
        to_manifold=_normalise,
        on_manifold=lambda v: (v.norm(dim=-1) - 1).abs() <= 1e-6,
    ),
}


# ---- methods ----------------------------------------------------------------------------------
def train_ours(task, theta, x, loss, ensemble, cfg, num_negatives=1):
    trainer = ManifoldNRE(task.prior, task.manifold)
    trainer.append_simulations(theta, x)
    # The same early-stopping patience as sbi's default (20 epochs).
    est = trainer.train(
        loss=loss,
        ensemble=ensemble,
        seed=0,
        max_steps=cfg["max_steps"],
        stop_after_epochs=20,
        num_negatives=num_negatives,
    )
    return trainer.build_posterior(est)


def train_sbi(task, theta, x, method, param, cfg):
    from sbi.inference import BNRE, NRE_A
    from sbi.neural_nets import classifier_nn

    spec = PARAMS[param]
    prior = spec["prior"]()
    if param == "raw 4-vector":
        # v ~ N(0, I_4) is a uniform direction (the simulated q = v / |v|) times a chi_4 radius.
        gen = torch.Generator().manual_seed(0)
        theta_sbi = theta * torch.randn(len(theta), 4, generator=gen).norm(dim=-1, keepdim=True)
    else:
        theta_sbi = spec["to_sbi"](theta)
    builder = classifier_nn("resnet", hidden_features=128, num_blocks=2)
    inference = (NRE_A if method == "NRE_A" else BNRE)(
        prior=prior, classifier=builder, show_progress_bars=False
    )
    est = inference.append_simulations(theta_sbi, x).train(
        training_batch_size=256, max_num_epochs=cfg["sbi_epochs"]
    )
    posterior = inference.build_posterior(
        est,
        sample_with="mcmc",
        mcmc_method="slice_np_vectorized",
        mcmc_parameters=dict(num_chains=50, thin=2, warmup_steps=50, init_strategy="resample"),
    )
    # The same learned ratio on the manifold, for coverage by importance resampling.
    on_manifold = ManifoldPosterior(
        SBIRatioEstimator(est, task.manifold, theta_transform=spec["to_sbi"]), task.prior
    )
    return posterior, on_manifold, spec


def evaluate(task, name, kind, model, obs, refs, modes, pairs, cfg):
    """All metrics of one trained model; kind is 'ours' or 'sbi'."""
    row = {"task": task.name, "method": name}
    c2sts, errors, off, map_t, samp_t, sir_t = [], [], [], [], [], []
    for i, xo in enumerate(obs):
        if kind == "ours":
            post = model
            start = time.perf_counter()
            est = post.map(xo, num_init_samples=1000, num_iter=300, seed=i)
            map_t.append(time.perf_counter() - start)
            start = time.perf_counter()
            samples = post.sample((cfg["num_samples"],), xo, method="mcmc", seed=i, **MCMC)
            samp_t.append(time.perf_counter() - start)
            start = time.process_time()
            post.sample((cfg["num_samples"],), xo, seed=i)  # the default sampler (SIR)
            sir_t.append(time.process_time() - start)
            raw = torch.cat([est[None], samples])
            bad = ~_on_manifold(task.manifold, raw)
        else:
            posterior, _, spec = model
            posterior.set_default_x(xo[None])
            torch.manual_seed(i)
            start = time.perf_counter()
            est_sbi = posterior.map(
                num_init_samples=1000, num_iter=300, num_to_optimize=100, show_progress_bars=False
            ).reshape(1, -1)
            map_t.append(time.perf_counter() - start)
            start = time.perf_counter()
            samples_sbi = posterior.sample((cfg["num_samples"],), show_progress_bars=False)
            samp_t.append(time.perf_counter() - start)
            raw = torch.cat([est_sbi, samples_sbi])
            if spec["on_manifold"] is not None:
                bad = ~spec["on_manifold"](raw)
            else:  # angles: invalid when outside the prior's box
                bad = ~torch.isfinite(spec["prior"]().log_prob(raw))
            est = task.manifold.projx(spec["to_manifold"](est_sbi[0]))
            samples = task.manifold.projx(spec["to_manifold"](samples_sbi))
        off.append(bad.float().mean())
        errors.append(float(task.manifold.dist(est, modes[i])))
        c2sts.append(c2st(samples, refs[i], manifold=task.manifold, seed=i))
    cov_post = model if kind == "ours" else model[1]
    start = time.perf_counter()
    cov = expected_coverage(cov_post, pairs, LEVELS, num_samples=cfg["coverage_samples"])
    row.update(
        c2st=sum(c2sts) / len(c2sts),
        c2st_all=c2sts,
        map_error_rad=sum(errors) / len(errors),
        coverage=dict(zip([str(v) for v in LEVELS], cov.coverage.tolist(), strict=True)),
        coverage_stderr=cov.stderr.tolist(),
        off_manifold=float(torch.stack(off).mean()),
        map_time_s=sum(map_t) / len(map_t),
        sample_time_s=sum(samp_t) / len(samp_t),
        sir_sample_cpu_s=sum(sir_t) / len(sir_t) if sir_t else float("nan"),
        coverage_time_s=time.perf_counter() - start,
    )
    return row


# Chains of our MCMC. With the exact ratio of the rotation task (``ExactRatioEstimator``), 50
# chains of 20 draws each gave C2ST 0.519 against exact samples, 200 chains of 5 draws 0.505
# in the same time (300 warm-up steps each; exact against exact: 0.50): draws of 50 chains
# are correlated enough for the classifier to notice. More chains and a longer warm-up than the
# posterior's defaults, so that the sampler adds as little as it can to the estimator's error.
MCMC = dict(num_chains=200, warmup=300, thin=5)


def _on_manifold(manifold, points, atol=1e-6):
    return ((manifold.projx(points) - points).abs() <= atol).all(-1)


def map_timing(repeats: int = 5) -> dict:
    """The MAP protocol on R^3 x S^3 (1000 draws, 300 steps) with a small untrained head."""
    manifold = Product(Euclidean(3), Quaternion())
    out = {}
    gen = torch.Generator().manual_seed(0)
    priors = {
        "box x uniform": ProductDistribution(
            [
                UniformBox(-torch.ones(3), torch.ones(3)),
                PowerSphericalMixture(Quaternion().random(1, generator=gen), torch.tensor(0.0)),
            ]
        ),
        "box x 20-mode antipodal PS mixture": ProductDistribution(
            [
                UniformBox(-torch.ones(3), torch.ones(3)),
                PowerSphericalMixture(
                    Quaternion().random(20, generator=gen), torch.tensor(8.0), antipodal=True
                ),
            ]
        ),
    }
    for hidden in (64, 128):
        torch.manual_seed(0)
        net = RatioNetwork(manifold, (16,), hidden_features=hidden, num_blocks=2)
        for pname, prior in priors.items():
            post = ManifoldPosterior(net, prior)
            x = torch.randn(16)
            post.map(x, num_iter=10, seed=0)
            for k in (1, 10, 100):
                times = []
                for r in range(repeats):
                    start = time.process_time()  # CPU: comparable on a shared machine
                    post.map(
                        x,
                        num_init_samples=1000,
                        num_to_optimize=k,
                        num_iter=300,
                        learning_rate=(0.008, 0.005),
                        seed=r,
                    )
                    times.append(time.process_time() - start)
                out[f"head {hidden}x2, {pname}, {k} optimised"] = min(times)
    return out


def run(cfg: dict) -> dict:
    torch.set_num_threads(1)
    tasks = [
        (DirectionTask(concentration=10.0), ["spherical angles"]),
        (RotationTask(noise=0.4), ["Euler ZYZ", "raw 4-vector"]),
    ]
    tasks = [(t, p) for t, p in tasks if t.name in cfg.get("tasks", ("direction", "rotation"))]
    if cfg.get("targets"):  # the rotation targets first: rows are saved as they finish
        tasks = tasks[::-1]
    rows = []
    for task, params in tasks:
        theta, x = task.sample_joint(cfg["num_simulations"], seed=0)
        _, obs = task.sample_joint(cfg["num_obs"], seed=1)
        refs = [
            task.reference_posterior(xo, cfg["num_samples"], seed=2 + i) for i, xo in enumerate(obs)
        ]
        modes = [task.posterior_mode(xo) for xo in obs]
        pairs = task.sample_joint(cfg["coverage_pairs"], seed=3)
        for loss, ensemble, k in cfg.get("ours", OURS):
            if (task.name, loss, ensemble, k) in cfg.get("skip", ()):
                continue
            start, cpu_start = time.perf_counter(), time.process_time()
            post = train_ours(task, theta, x, loss, ensemble, cfg, num_negatives=k)
            train_time, train_cpu = time.perf_counter() - start, time.process_time() - cpu_start
            name = f"sbi_manifold {loss.upper().replace('_', '-')}" + (
                f" x{ensemble} ensemble" if ensemble > 1 else ""
            )
            name += f" (K={k})" if k > 1 else ""
            if ensemble > 1 and loss == "nre_b":
                name += ", mean log ratio"
            row = evaluate(task, name, "ours", post, obs, refs, modes, pairs, cfg)
            rows.append({**row, "train_time_s": train_time, "train_cpu_s": train_cpu})
            print(json.dumps(rows[-1]), flush=True)
            _save_partial(rows, cfg)
        for param in params if cfg.get("sbi", True) else ():
            methods = ("NRE_A", "BNRE") if param != "raw 4-vector" else ("NRE_A",)
            methods = methods[:1] if cfg.get("targets") else methods
            for method in methods:
                torch.manual_seed(0)  # sbi draws its split and batches from torch's generator
                start, cpu_start = time.perf_counter(), time.process_time()
                model = train_sbi(task, theta, x, method, param, cfg)
                train_time = time.perf_counter() - start
                train_cpu = time.process_time() - cpu_start
                row = evaluate(
                    task, f"sbi {method} ({param})", "sbi", model, obs, refs, modes, pairs, cfg
                )
                rows.append({**row, "train_time_s": train_time, "train_cpu_s": train_cpu})
                print(json.dumps(rows[-1]), flush=True)
                _save_partial(rows, cfg)
    return {
        "config": cfg,
        "rows": rows,
        "map_timing_s": map_timing(),
        "machine": f"{platform.processor() or platform.machine()}, torch "
        f"{torch.__version__}, 1 thread",
    }


OURS = (("nre", 1, 1), ("bnre", 1, 1), ("nre", 4, 1), ("nre_b", 1, 15), ("nre_b", 4, 63))


def _save_partial(rows: list, cfg: dict) -> None:
    """Rows so far, so that an interrupted run leaves its measurements behind."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    stem = "compare_sbi" if cfg["num_simulations"] >= 10_000 else "compare_sbi_quick"
    stem += "_targets" if cfg.get("targets") else ""
    path = RESULTS / f"{stem}.partial.json"
    path.write_text(json.dumps({"config": cfg, "rows": rows}, indent=2))


TARGETS = {"coverage_tolerance": 0.03, "rotation_map_deg": 3.0, "rotation_c2st": 0.53}


def targets_markdown(result: dict) -> list[str]:
    """Each row of ours against the issue's targets."""
    lines = ["", "Targets (ours): coverage within 0.03 of nominal at 0.5 / 0.8 / 0.95 on both "
             "tasks; on the rotation task a MAP error of at most 3 degrees and a C2ST of at most "
             "0.53.", ""]  # fmt: skip
    for r in result["rows"]:
        if not r["method"].startswith("sbi_manifold"):
            continue
        gaps = [abs(r["coverage"][k] - float(k)) for k in ("0.5", "0.8", "0.95")]
        parts = [f"coverage max gap {max(gaps):.3f} ({'met' if max(gaps) <= 0.03 else 'missed'})"]
        if r["task"] == "rotation":
            deg = math.degrees(r["map_error_rad"])
            parts.append(f"MAP {deg:.1f} deg ({'met' if deg <= 3.0 else 'missed'})")
            parts.append(f"C2ST {r['c2st']:.3f} ({'met' if r['c2st'] <= 0.53 else 'missed'})")
        lines.append(f"- {r['task']}, {r['method']}: " + "; ".join(parts))
    return lines


def to_markdown(result: dict, command: str) -> str:
    cfg = result["config"]
    lines = [
        "# sbi_manifold vs sbi 0.27 on tasks with exact posteriors",
        "",
        f"Command: `{command}` ({result['machine']}).",
        "",
        f"{cfg['num_simulations']} simulations per task, {cfg['num_obs']} test observations "
        f"(C2ST and MAP, {cfg['num_samples']} samples each), {cfg['coverage_pairs']} pairs for "
        f"coverage ({cfg['coverage_samples']} samples each). C2ST: 0.5 is perfect. MAP error: "
        "geodesic distance (rad; rotation angle for quaternions) to the exact mode. Off manifold: "
        "share of returned points (MAP and samples) off the manifold or outside the prior. "
        "Ours: NRE and BNRE (binary cross-entropy, one negative per positive), a x4 NRE "
        "ensemble (average ratio), NRE-B (the contrastive loss, K = 15 negatives per positive) "
        "and a x4 NRE-B ensemble with K = 63 (average log ratio: NRE-B members are exact up to a "
        "constant per observation). Samples: ours by Riemannian random-walk MCMC "
        f"({MCMC['num_chains']} chains, {MCMC['warmup']} warm-up steps, thin {MCMC['thin']}), sbi "
        "by its own slice sampler (50 chains); MAP: ours "
        "Riemannian Adam (1000 prior draws, 10 optimised, 300 steps), sbi its own `map()` (1000 "
        "draws, 100 optimised, 300 steps). Coverage: each method's learned ratio times the "
        "prior on the manifold, HPD ranks from importance-resampled draws (sbi's ratio through "
        "`SBIRatioEstimator`, queried at the raw 4-vector q * E|v| = 1.88 q).",
        "",
        "| task | method | C2ST | MAP err (rad) | MAP err (deg) | cov 0.5 | cov 0.8 | cov 0.95 "
        "| off manifold | train (s) | train CPU (s) | MAP (s) | 1000 samples (s) "
        "| 1000 SIR samples, CPU (s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in result["rows"]:
        c = r["coverage"]
        lines.append(
            f"| {r['task']} | {r['method']} | {r['c2st']:.3f} | {r['map_error_rad']:.3f} | "
            f"{math.degrees(r['map_error_rad']):.1f} | "
            f"{c['0.5']:.3f} | {c['0.8']:.3f} | {c['0.95']:.3f} | {r['off_manifold']:.2f} | "
            f"{r['train_time_s']:.0f} | {r.get('train_cpu_s', float('nan')):.0f} | "
            f"{r['map_time_s']:.2f} | {r['sample_time_s']:.2f} | "
            f"{r.get('sir_sample_cpu_s', float('nan')):.3f} |"
        )
    se = result["rows"][0]["coverage_stderr"]
    lines += [
        "",
        f"Coverage standard errors at 0.5 / 0.8 / 0.95: {' / '.join(f'{s:.3f}' for s in se)}.",
        *targets_markdown(result),
        "",
        "Wall times are those of a shared machine; train CPU is the process time of training "
        "(one thread), the figure to compare across runs.",
        "",
        "MAP protocol timing on R^3 x S^3 (1000 prior draws scored, 300 Riemannian Adam "
        "steps, best of 5, one thread, CPU time):",
        "",
    ]
    for k, v in result["map_timing_s"].items():
        lines.append(f"- {k}: {v:.3f} s")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a small smoke run")
    parser.add_argument(
        "--targets",
        action="store_true",
        help="only the rows the targets are about: ours NRE, NRE-B and an NRE-B ensemble on "
        "both tasks, and sbi's NRE_A on each parameterisation (written to compare_sbi_targets.*)",
    )
    args = parser.parse_args()
    cfg = dict(
        num_simulations=10_000,
        num_obs=5,
        num_samples=1000,
        coverage_pairs=1000,
        coverage_samples=500,
        max_steps=10_000,
        sbi_epochs=200,
    )
    if args.quick:
        cfg = dict(
            num_simulations=1000,
            num_obs=2,
            num_samples=300,
            coverage_pairs=30,
            coverage_samples=100,
            max_steps=300,
            sbi_epochs=3,
        )
    if args.targets:
        cfg.update(ours=(("nre", 1, 1), ("nre_b", 1, 15), ("nre_b", 4, 63)), targets=True)
    result = run(cfg)
    stem = "compare_sbi_quick" if args.quick else "compare_sbi"
    stem += "_targets" if args.targets else ""
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{stem}.json").write_text(json.dumps(result, indent=2))
    command = "python benchmarks/compare_sbi.py" + (" --quick" if args.quick else "")
    command += " --targets" if args.targets else ""
    (RESULTS / f"{stem}.md").write_text(to_markdown(result, command))
    print(to_markdown(result, command))


if __name__ == "__main__":
    main()
