"""Speed of the posterior's inner loops: MAP (the block-geometry steps against geoopt's
optimisers), sampling, and the batched forms against per-observation loops.

Everything runs on one thread. Times are the best of several repeats, in process CPU time (the
figure that compares across runs on a shared machine) and wall time.

    python benchmarks/map_speed.py            # writes benchmarks/results/map_speed.{json,md}
    python benchmarks/map_speed.py --quick    # fewer repeats
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

import torch

from sbi_manifold.diagnostics import expected_coverage
from sbi_manifold.distributions import (
    PowerSphericalMixture,
    ProductDistribution,
    UniformBox,
    without_validation,
)
from sbi_manifold.inference import ManifoldPosterior
from sbi_manifold.manifolds import Euclidean, Product, Quaternion
from sbi_manifold.nn import RatioNetwork
from simulators.toy import DirectionTask
from simulators.toy.exact import ExactRatioEstimator

RESULTS = Path(__file__).parent / "results"
MAP_TARGET_S = 0.25
SAMPLE_TARGET_S = 0.1


def timed(fn: Callable[[], object], repeats: int) -> dict:
    """Best-of-``repeats`` CPU and wall seconds of ``fn()`` (after one warm-up call)."""
    fn()
    cpu, wall = [], []
    for _ in range(repeats):
        c, w = time.process_time(), time.perf_counter()
        fn()
        cpu.append(time.process_time() - c)
        wall.append(time.perf_counter() - w)
    return {"cpu_s": min(cpu), "wall_s": min(wall)}


def _map_rows(hidden: int, prior, manifold, repeats: int) -> dict:
    """MAP timings with a head of width ``hidden``: Adam (1, 10, 100 optimised) and SGD with the
    block-geometry steps and with geoopt's optimisers, and the head's own cost per step."""
    out = {}
    torch.manual_seed(0)
    net = RatioNetwork(manifold, (16,), hidden_features=hidden, num_blocks=2)
    post = ManifoldPosterior(net, prior)
    x = torch.randn(16)
    kw = dict(num_init_samples=1000, num_iter=300, learning_rate=(0.008, 0.005), seed=0)
    for backend in ("block", "geoopt"):
        for k in (1, 10, 100):
            run = partial(post.map, x, num_to_optimize=k, backend=backend, **kw)
            out[f"{backend} adam, head {hidden}x2, {k} optimised"] = {
                **timed(run, repeats),
                "value": float(run(return_result=True).value),
            }
        run = partial(post.map, x, num_to_optimize=10, optimizer="sgd", backend=backend, **kw)
        out[f"{backend} sgd, head {hidden}x2, 10 optimised"] = timed(run, repeats)
    log_ratio = post._log_ratio_fn(*post._single(x, None))
    th = prior.sample((10,)).requires_grad_(True)
    out[f"per step: head {hidden}x2 forward+backward, 10 points (x300)"] = timed(
        lambda: [torch.autograd.grad(log_ratio(th).sum(), th) for _ in range(300)], repeats
    )
    return out


def map_protocol(repeats: int) -> dict:
    """The paper's MAP protocol on R^3 x S^3: 1000 prior draws, the best optimised 300 steps."""
    manifold = Product(Euclidean(3), Quaternion())
    gen = torch.Generator().manual_seed(0)
    prior = ProductDistribution(
        [
            UniformBox(-torch.ones(3), torch.ones(3)),
            PowerSphericalMixture(
                Quaternion().random(20, generator=gen), torch.tensor(8.0), antipodal=True
            ),
        ]
    )
    out = {}
    for hidden in (64, 128):
        out.update(_map_rows(hidden, prior, manifold, repeats))
    th = prior.sample((10,)).requires_grad_(True)
    unchecked = without_validation(prior)  # as the MAP evaluates it
    out["per step: prior forward+backward, 10 points (x300)"] = timed(
        lambda: [torch.autograd.grad(unchecked.log_prob(th).sum(), th) for _ in range(300)],
        repeats,
    )
    return out


#: The posterior's former MCMC defaults (400 steps), timed for comparison with the current ones
#: (100 chains started from SIR draws, 100 warm-up steps, thin 3: 130 steps).
FORMER_MCMC = dict(num_chains=50, warmup=300, thin=5)


def sampling(repeats: int) -> dict:
    """1000 posterior samples on the direction task, with the exact ratio and with a 128x2
    ratio network (untrained: its cost is that of a trained one): SIR (the default), MCMC with
    the posterior's default settings and with :data:`FORMER_MCMC`."""
    task = DirectionTask(concentration=10.0)
    x = task.sample_joint(1, seed=0)[1][0]
    torch.manual_seed(0)
    estimators = {
        "exact ratio": ExactRatioEstimator(task),
        "head 128x2": RatioNetwork(task.manifold, task.x_shape, hidden_features=128, num_blocks=2),
    }
    settings = {
        "sir": {},
        "mcmc": {"method": "mcmc"},
        "mcmc, former defaults": {"method": "mcmc", **FORMER_MCMC},
    }
    out = {}
    for est_name, est in estimators.items():
        post = ManifoldPosterior(est, task.prior)
        for name, kw in settings.items():
            out[f"1000 samples, {name}, {est_name}"] = timed(
                lambda kw=kw, post=post: post.sample((1000,), x, seed=0, **kw), repeats
            )
    return out


def verdicts(result: dict) -> list[str]:
    """The two targets against the measured CPU times."""
    lines = []
    for hidden in (64, 128):
        for k in (1, 10):
            row = result["map"][f"block adam, head {hidden}x2, {k} optimised"]
            ok = "met" if row["cpu_s"] <= MAP_TARGET_S else "missed"
            lines.append(
                f"- MAP protocol, head {hidden}x2, {k} optimised: {row['cpu_s']:.3f} s CPU "
                f"(target {MAP_TARGET_S} s: {ok})"
            )
    for name, row in result["sampling"].items():
        if "head 128x2" in name and "former" not in name:
            ok = "met" if row["cpu_s"] <= SAMPLE_TARGET_S else "missed"
            lines.append(f"- {name}: {row['cpu_s']:.3f} s CPU (target {SAMPLE_TARGET_S} s: {ok})")
    return lines


def batched(repeats: int, n_obs: int = 100) -> dict:
    """B = 100 observations: batched MAP, SIR samples and coverage against loops."""
    task = DirectionTask(concentration=10.0, prior_mean=(0.0, 0.0, 1.0), prior_concentration=3.0)
    post = ManifoldPosterior(ExactRatioEstimator(task), task.prior)
    theta, x = task.sample_joint(n_obs, seed=0)
    out = {}
    kw = dict(num_init_samples=1000, num_iter=300, seed=0)
    out["MAP, loop"] = timed(lambda: [post.map(xi, **kw) for xi in x], max(1, repeats // 2))
    out["MAP, batched"] = timed(lambda: post.map_batched(x, **kw), repeats)
    out["500 SIR samples each, loop"] = timed(
        lambda: [post.sample((500,), xi, seed=0) for xi in x], repeats
    )
    out["500 SIR samples each, batched"] = timed(
        lambda: post.sample_batched((500,), x, seed=0), repeats
    )
    out["coverage (500 samples), per pair"] = timed(
        lambda: expected_coverage(
            post, (theta, x), num_samples=500, sample_kwargs={"method": "sir"}
        ),
        max(1, repeats // 2),
    )
    out["coverage (500 samples), batched"] = timed(
        lambda: expected_coverage(post, (theta, x), num_samples=500), repeats
    )
    for what in ("MAP", "500 SIR samples each"):
        out[f"{what}: speed-up"] = out[f"{what}, loop"]["cpu_s"] / out[f"{what}, batched"]["cpu_s"]
    out["coverage: speed-up"] = (
        out["coverage (500 samples), per pair"]["cpu_s"]
        / out["coverage (500 samples), batched"]["cpu_s"]
    )
    est_b = post.map_batched(x, **kw)
    est_l = torch.stack([post.map(xi, **kw) for xi in x])
    out["MAP, batched vs loop: max angle (rad)"] = float(task.manifold.dist(est_b, est_l).max())
    return out


def to_markdown(result: dict) -> str:
    lines = [
        "# Speed of MAP, sampling and the batched forms",
        "",
        f"Command: `{result['command']}` ({result['machine']}, torch {result['torch']}, 1 thread). "
        "Best of several repeats; CPU = process time (comparable across runs on a shared "
        "machine), wall = elapsed. Load average of the 2-core machine (other work running): "
        f"{result['load_average_before']:.1f} before, {result['load_average_after']:.1f} after.",
        "",
        "Targets: MAP protocol (1000 draws, 300 steps, 20-mode antipodal prior) at most 0.25 s; "
        "1000 samples on the direction task at most 0.1 s. "
        f"MCMC at the posterior's defaults; former defaults: {FORMER_MCMC}.",
        "",
        *verdicts(result),
        "",
        "| measurement | CPU (s) | wall (s) | value |",
        "|---|---|---|---|",
    ]
    for section in ("map", "sampling", "batched"):
        for name, v in result[section].items():
            if isinstance(v, dict):
                val = f"{v['value']:.4f}" if "value" in v else ""
                lines.append(f"| {name} | {v['cpu_s']:.3f} | {v['wall_s']:.3f} | {val} |")
            else:
                lines.append(f"| {name} | | | {v:.3g} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats")
    args = parser.parse_args()
    torch.set_num_threads(1)
    repeats = 2 if args.quick else 5
    result = {
        "command": "python benchmarks/map_speed.py" + (" --quick" if args.quick else ""),
        "machine": platform.machine(),
        "torch": torch.__version__,
        "load_average_before": os.getloadavg()[0],
        "map": map_protocol(repeats),
        "sampling": sampling(repeats),
        "batched": batched(repeats),
        "load_average_after": os.getloadavg()[0],
    }
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "map_speed.json").write_text(json.dumps(result, indent=2))
    (RESULTS / "map_speed.md").write_text(to_markdown(result))
    print(to_markdown(result))


if __name__ == "__main__":
    main()
