r"""The grasp pipeline behind ``sbi-grasp``: train the ensemble, plan grasps, evaluate them.

Grasp planning on a scene (paper, "Maximum a posteriori estimation" and "Simulated
experiments"): with :math:`\hat r` the ensemble's ratio and :math:`p(h \mid V)` the prior,

- MAP: :math:`\arg\max_h \log \hat r(S{=}1 \mid h, V) + \log p(h \mid V)`; MLE: the same without
  the prior term, over the prior's support. 1000 prior draws are scored, the best is kept and
  optimised for 300 Riemannian steps h <- exp_h(alpha grad f) (position step 0.008, orientation
  step 0.005: the paper's plain gradient steps; ``optimizer="adam"`` takes Riemannian Adam steps
  instead, whose step length does not shrink where the estimated log ratio is flat). The
  position step is projected onto the prior's box of the scene (``ManifoldPosterior.map``), so
  a grasp whose best position lies on the box's boundary is reached and the iterate never
  leaves the support.
- best-of-prior: the prior draw with the largest :math:`\hat r(S{=}1 \mid h, V)` (no gradient
  steps); random: the success rate of plain prior draws (the data's base rate).

The paper recomputes the MAP (at most 3 times) when the path planner fails. This simulator has a
floating hand and no planner; its nearest counterpart is a grasp whose pre-grasp pose is already
in collision, so a planned grasp that ends as ``"collision"`` is recomputed from fresh prior
draws, at most ``max_recomputes`` times; success rates are reported for the first attempt and
after recomputing. Every stage is seeded; training (per ensemble member) and evaluation (per
scene) resume from what is on disk.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from sbi_manifold.inference import EnsembleRatioEstimator, ManifoldNRE, ManifoldPosterior
from simulators.grasping.data import GraspDataset, scene_seed
from simulators.grasping.network import (
    ContextGraspPrior,
    GraspNetworkConfig,
    GraspRatioNetwork,
    grasp_manifold,
    load_model,
    pack_context,
    save_model,
)

__all__ = ["METHODS", "TrainOptions", "EvalConfig", "train_model", "grasp_posterior",
           "scene_context", "plan_grasp", "evaluate_model", "summarize", "format_results"]

METHODS = ("map", "mle", "best_of_prior")


@dataclass(frozen=True)
class TrainOptions:
    """Training of the ensemble (see ``ManifoldNRE.train``); member i uses seed ``seed + i``;
    ``rotations``: copies of every scene turned about the vertical (``data.rotate_scenes``)."""

    ensemble: int = 3
    epochs: int = 20
    batch_size: int = 256
    learning_rate: float = 1e-3
    stop_after_epochs: int = 5
    seed: int = 0
    rotations: int = 4


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation on unseen scenes (defaults: the paper's MAP protocol)."""

    object_set: str = "test"
    num_scenes: int = 15
    seed: int = 1000
    num_init_samples: int = 1000
    num_to_optimize: int = 1
    num_iter: int = 300
    learning_rate: tuple[float, float] = (0.008, 0.005)
    optimizer: str = "sgd"
    max_recomputes: int = 3
    baseline_grasps: int = 32


def _atomic_json(path: Path, payload: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(payload, indent=2))
    os.replace(tmp, path)


def train_model(data: str | os.PathLike, out: str | os.PathLike,
                options: TrainOptions | None = None, config: GraspNetworkConfig | None = None,
                show_progress: bool = True, log=print) -> EnsembleRatioEstimator:
    """Train (or resume) the ensemble on a dataset folder and save it to ``out``.

    Each member is trained by ``ManifoldNRE`` on the scene-grouped data (negatives drawn from
    the conditional prior p(h | V)) and saved to ``out/member-i`` when done; members already on
    disk are loaded instead. The ensemble is written to ``out`` (``network.save_model``).

    Raises:
        ValueError: ``out`` holds a training run with other options, network or data.
    """
    options, config = options or TrainOptions(), config or GraspNetworkConfig()
    out = Path(out)
    dataset = GraspDataset(data)
    run = json.loads(json.dumps({"options": asdict(options), "network": config.to_dict(),
                                 "data": asdict(dataset.config)}))
    meta = out / "train.json"
    if meta.is_file() and json.loads(meta.read_text()) != run:
        raise ValueError(f"{str(out)!r} holds a model trained with other options, network or "
                         "data; use another --out or delete it")
    out.mkdir(parents=True, exist_ok=True)
    _atomic_json(meta, run)
    theta, x, contexts, index = dataset.simulations(options.rotations)
    turned = (f", each also turned by multiples of {360 // options.rotations} degrees "
              f"({len(contexts)} scenes)" if options.rotations > 1 else "")
    log(f"training on {len(dataset)} scenes x {dataset.success.shape[1]} grasps "
        f"({int(dataset.success.sum())} successes, {dataset.success.mean():.1%}){turned}")
    trainer = ManifoldNRE(ContextGraspPrior(config.prior, config.resolution), grasp_manifold(),
                          estimator=GraspRatioNetwork(config))
    trainer.append_simulations(theta, x, contexts, context_index=index)
    members = []
    for i in range(options.ensemble):
        folder = out / f"member-{i}"
        if (folder / "model.json").is_file():
            member, _ = load_model(folder)
            log(f"member {i}: loaded from {folder}")
        else:
            member = trainer.train(ensemble=1, batch_size=options.batch_size,
                                   learning_rate=options.learning_rate,
                                   max_epochs=options.epochs,
                                   stop_after_epochs=options.stop_after_epochs,
                                   seed=options.seed + i, show_progress=show_progress)
            save_model(member, config, folder)
            h = member.history
            log(f"member {i}: {h.epochs} epochs in {h.seconds:.0f} s, best validation loss "
                f"{h.best_validation_loss:.4f} at epoch {h.best_epoch + 1} (chance: ln 2 = 0.6931)")
        members.append(member)
    ensemble = EnsembleRatioEstimator(members).eval()
    ensemble.history = [m.history for m in members]
    save_model(ensemble, config, out)
    return ensemble


def grasp_posterior(estimator, config: GraspNetworkConfig) -> ManifoldPosterior:
    """p(h | S, V) = r(S | h, V) p(h | V) over packed scene contexts."""
    return ManifoldPosterior(estimator, ContextGraspPrior(config.prior, config.resolution),
                             grasp_manifold())


def scene_context(scene) -> torch.Tensor:
    """The packed context (N^3 + 10,) of a simulator ``Scene``."""
    return pack_context(scene.tsdf, scene.object_pose, scene.bbox[0], scene.bbox[1])


def plan_grasp(posterior: ManifoldPosterior, context: torch.Tensor, method: str,
               config: EvalConfig, seed: int) -> np.ndarray:
    """A grasp (7,) float64 for one scene, conditioned on S = 1.

    MAP and MLE are ``posterior.map`` (with and without the prior term): its Riemannian steps
    are projected onto the prior's position box of this scene, so both estimates stay on the
    support of p(h | V) and a maximiser on the box's boundary is reached.

    Args:
        posterior: from :func:`grasp_posterior`.
        context: the scene's packed context.
        method: ``"map"``, ``"mle"`` or ``"best_of_prior"``.
        config: the protocol (prior draws, steps, step sizes, optimiser).
        seed: seed of the prior draws (the same draws for every method).
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    success = torch.ones(1)  # condition on S = 1
    if method == "best_of_prior":
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            draws = posterior.prior_at(context).sample((config.num_init_samples,)).reshape(-1, 7)
        h = draws[torch.argmax(posterior.log_ratio(draws, success, context))]
    else:
        h = posterior.map(success, context, num_init_samples=config.num_init_samples,
                          num_to_optimize=config.num_to_optimize, num_iter=config.num_iter,
                          learning_rate=config.learning_rate, prior=method == "map",
                          optimizer=config.optimizer, seed=seed)
    h = h.detach().double().numpy()
    h[3:] /= np.linalg.norm(h[3:])
    return h


def _auc(scores: np.ndarray, labels: np.ndarray) -> float | None:
    """Probability that a random success scores above a random failure (ties count 1/2)."""
    pos, neg = scores[labels], scores[~labels]
    if len(pos) == 0 or len(neg) == 0:
        return None
    greater = (pos[:, None] > neg[None, :]).mean() + 0.5 * (pos[:, None] == neg[None, :]).mean()
    return float(greater)


def _evaluate_scene(sim, posterior, scene, config: EvalConfig) -> dict:
    ctx = scene_context(scene)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(scene.seed)
        hs = sim.prior(scene).sample((config.baseline_grasps,)).double()
    baseline = sim.simulate_many(hs.numpy(), scene)
    log_r = posterior.log_ratio(hs.float(), torch.ones(1), ctx).numpy()
    record = {
        "seed": scene.seed, "object": scene.latent.object_name,
        "random": {"success_rate": float(np.mean([o.success for o in baseline])),
                   "log_r": log_r.tolist(), "success": [bool(o.success) for o in baseline]},
    }
    for m, method in enumerate(METHODS):
        attempts = []
        for attempt in range(config.max_recomputes + 1):
            h = plan_grasp(posterior, ctx, method, config, seed=scene.seed * 100 + 10 * m + attempt)
            outcome = sim.simulate(h, scene)
            attempts.append({"h": h.tolist(), "reason": outcome.reason})
            if outcome.reason != "collision":
                break
        record[method] = {"attempts": attempts, "first": attempts[0]["reason"] == "success",
                          "final": attempts[-1]["reason"] == "success"}
    return record


def evaluate_model(estimator, network_config: GraspNetworkConfig,
                   config: EvalConfig | None = None, out: str | os.PathLike | None = None,
                   show_progress: bool = True) -> dict:
    """Plan and simulate grasps on ``config.num_scenes`` unseen scenes.

    Scene j is ``scene_seed(config.seed, j)`` of ``config.object_set`` (scenes whose TSDF shows
    no object are skipped). With ``out``, every scene's record is written to
    ``out/scenes/<seed>.json`` and reused when the evaluation is run again with the same config,
    and the summary goes to ``out/results.json``.

    Returns:
        ``{"config", "scenes": [records], "summary": {method: rates}}``.
    """
    from tqdm.auto import tqdm

    from simulators.grasping.simulator import GraspSimulator

    config = config or EvalConfig()
    cache = None
    if out is not None:
        cache = Path(out) / "scenes"
        cache.mkdir(parents=True, exist_ok=True)
        meta = Path(out) / "eval_config.json"
        wanted = json.loads(json.dumps(asdict(config)))
        if meta.is_file() and json.loads(meta.read_text()) != wanted:
            raise ValueError(f"{str(out)!r} holds an evaluation with another config; use another "
                             "--out or delete it")
        _atomic_json(meta, asdict(config))
    posterior = grasp_posterior(estimator, network_config)
    records = []
    with GraspSimulator(config.object_set) as sim:
        for j in tqdm(range(config.num_scenes), desc="evaluating", unit="scene",
                      disable=not show_progress):
            seed = scene_seed(config.seed, j)
            path = None if cache is None else cache / f"{seed}.json"
            if path is not None and path.is_file():
                records.append(json.loads(path.read_text()))
                continue
            try:
                scene = sim.sample_scene(seed)
            except ValueError:
                continue
            record = _evaluate_scene(sim, posterior, scene, config)
            if path is not None:
                _atomic_json(path, record)
            records.append(record)
    results = {"config": asdict(config), "scenes": records, "summary": summarize(records)}
    if out is not None:
        _atomic_json(Path(out) / "results.json", results)
    return results


def summarize(records: Sequence[dict]) -> dict:
    """Success rates per method over scene records (see :func:`evaluate_model`)."""
    n = len(records)
    summary = {"scenes": n}
    if n == 0:
        return summary
    summary["random"] = {"success_rate": float(np.mean([r["random"]["success_rate"]
                                                        for r in records]))}
    for method in METHODS:
        summary[method] = {
            "first_attempt": float(np.mean([r[method]["first"] for r in records])),
            "with_recomputes": float(np.mean([r[method]["final"] for r in records])),
            "mean_attempts": float(np.mean([len(r[method]["attempts"]) for r in records])),
            "final_reasons": _count([r[method]["attempts"][-1]["reason"] for r in records]),
        }
    scores = np.concatenate([r["random"]["log_r"] for r in records])
    labels = np.concatenate([r["random"]["success"] for r in records]).astype(bool)
    summary["auc_prior_grasps"] = _auc(scores, labels)
    return summary


def _count(values: Sequence[str]) -> dict[str, int]:
    out: dict[str, int] = {}
    for v in values:
        out[v] = out.get(v, 0) + 1
    return out


def format_results(summary: dict) -> str:
    """A plain-text table of :func:`summarize`'s output."""
    n = summary["scenes"]
    if n == 0:
        return "no scenes evaluated"
    lines = [f"{'method':<28}{'success (1st try)':>18}{'success (<=3 redo)':>20}{'tries':>7}  "
             "final outcomes", "-" * 96]
    names = {"map": "MAP  (r x prior, S=1)", "mle": "MLE  (r only, S=1)",
             "best_of_prior": "best of 1000 prior (by r)"}
    for method in METHODS:
        s = summary[method]
        reasons = ", ".join(f"{k} {v}" for k, v in sorted(s["final_reasons"].items()))
        lines.append(f"{names[method]:<28}{s['first_attempt']:>18.1%}{s['with_recomputes']:>20.1%}"
                     f"{s['mean_attempts']:>7.2f}  {reasons}")
    lines.append(f"{'random prior sample':<28}{summary['random']['success_rate']:>18.1%}"
                 f"{'':>20}{'':>7}  (mean over the baseline draws)")
    auc = summary.get("auc_prior_grasps")
    lines.append("-" * 96)
    lines.append(f"{n} unseen scenes; AUC of log r(S=1|h,V) separating successful from failed "
                 f"prior grasps: {'n/a' if auc is None else f'{auc:.3f}'} (0.5 = chance)")
    return "\n".join(lines)
