"""Evaluation of planned grasps on unseen scenes: success rates per method, outcome reasons.

Scene j of an evaluation is ``scene_seed(seed, j)`` of an object set; every method plans on the
same scenes from the same prior draws, and every planned grasp is executed by the simulator.
Per-scene records are cached on disk, so an interrupted evaluation resumes.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from simulators.grasping.data.shards import scene_seed, write_json_atomic
from simulators.grasping.network import GraspNetworkConfig
from simulators.grasping.planning import (
    METHODS,
    PlanConfig,
    grasp_posterior,
    plan_grasp,
    scene_context,
)
from simulators.grasping.simulator import GraspSimulator

__all__ = ["EvalConfig", "evaluate_model", "summarize_evaluation", "format_results"]


@dataclass(frozen=True)
class EvalConfig(PlanConfig):
    """Evaluation on unseen scenes: which scenes, and the planning protocol of
    :class:`~simulators.grasping.planning.PlanConfig` (the paper's MAP protocol by default)."""

    object_set: str = "test"
    num_scenes: int = 15
    seed: int = 1000
    max_recomputes: int = 3
    baseline_grasps: int = 32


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
        "seed": scene.seed,
        "object": scene.latent.object_name,
        "random": {
            "success_rate": float(np.mean([o.success for o in baseline])),
            "log_r": log_r.tolist(),
            "success": [bool(o.success) for o in baseline],
        },
    }
    for m, method in enumerate(METHODS):
        attempts = []
        for attempt in range(config.max_recomputes + 1):
            h = plan_grasp(posterior, ctx, method, config, seed=scene.seed * 100 + 10 * m + attempt)
            outcome = sim.simulate(h, scene)
            attempts.append({"h": h.tolist(), "reason": outcome.reason})
            if outcome.reason != "collision":
                break
        record[method] = {
            "attempts": attempts,
            "first": attempts[0]["reason"] == "success",
            "final": attempts[-1]["reason"] == "success",
        }
    return record


def evaluate_model(
    estimator,
    network_config: GraspNetworkConfig,
    config: EvalConfig | None = None,
    out: str | os.PathLike | None = None,
    show_progress: bool = True,
) -> dict:
    """Plan and simulate grasps on ``config.num_scenes`` unseen scenes.

    Scene j is ``scene_seed(config.seed, j)`` of ``config.object_set`` (scenes whose TSDF shows
    no object are skipped). With ``out``, every scene's record is written to
    ``out/scenes/<seed>.json`` and reused when the evaluation is run again with the same config,
    and the summary goes to ``out/results.json``.

    Returns:
        ``{"config", "scenes": [records], "summary": {method: rates}}``.
    """
    from tqdm.auto import tqdm

    config = config or EvalConfig()
    cache = None
    if out is not None:
        cache = Path(out) / "scenes"
        cache.mkdir(parents=True, exist_ok=True)
        meta = Path(out) / "eval_config.json"
        wanted = json.loads(json.dumps(asdict(config)))
        if meta.is_file() and json.loads(meta.read_text()) != wanted:
            raise ValueError(
                f"{str(out)!r} holds an evaluation with another config; use another "
                "--out or delete it"
            )
        write_json_atomic(meta, asdict(config))
    posterior = grasp_posterior(estimator, network_config)
    records = []
    with GraspSimulator(config.object_set) as sim:
        for j in tqdm(
            range(config.num_scenes), desc="evaluating", unit="scene", disable=not show_progress
        ):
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
                write_json_atomic(path, record)
            records.append(record)
    results = {
        "config": asdict(config),
        "scenes": records,
        "summary": summarize_evaluation(records),
    }
    if out is not None:
        write_json_atomic(Path(out) / "results.json", results)
    return results


def summarize_evaluation(records: Sequence[dict]) -> dict:
    """Success rates per method over scene records (see :func:`evaluate_model`)."""
    n = len(records)
    summary = {"scenes": n}
    if n == 0:
        return summary
    summary["random"] = {
        "success_rate": float(np.mean([r["random"]["success_rate"] for r in records]))
    }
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
    """A plain-text table of :func:`summarize_evaluation`'s output."""
    n = summary["scenes"]
    if n == 0:
        return "no scenes evaluated"
    lines = [
        f"{'method':<28}{'success (1st try)':>18}{'success (<=3 redo)':>20}{'tries':>7}  "
        "final outcomes",
        "-" * 96,
    ]
    names = {
        "map": "MAP  (r x prior, S=1)",
        "mle": "MLE  (r only, S=1)",
        "best_of_prior": "best of 1000 prior (by r)",
    }
    for method in METHODS:
        s = summary[method]
        reasons = ", ".join(f"{k} {v}" for k, v in sorted(s["final_reasons"].items()))
        lines.append(
            f"{names[method]:<28}{s['first_attempt']:>18.1%}{s['with_recomputes']:>20.1%}"
            f"{s['mean_attempts']:>7.2f}  {reasons}"
        )
    lines.append(
        f"{'random prior sample':<28}{summary['random']['success_rate']:>18.1%}"
        f"{'':>20}{'':>7}  (mean over the baseline draws)"
    )
    auc = summary.get("auc_prior_grasps")
    lines.append("-" * 96)
    lines.append(
        f"{n} unseen scenes; AUC of log r(S=1|h,V) separating successful from failed "
        f"prior grasps: {'n/a' if auc is None else f'{auc:.3f}'} (0.5 = chance)"
    )
    return "\n".join(lines)
