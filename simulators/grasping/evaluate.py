r"""Evaluation of planned grasps on unseen scenes (``sbi-grasp evaluate``).

Scene :math:`j` of an evaluation is ``scene_seed(seed, j)`` of an object set; every method plans
on the same scenes, from the same prior draws (seed per scene and attempt), and every planned
grasp is executed by the simulator. Methods: ``map``, ``mle``, ``best_of_prior``, ``prior`` (a
random prior draw) and ``geometric`` (:func:`~simulators.grasping.planning.geometric_grasp`).

Recomputing (paper: at most 3 times when the path planner fails): a grasp whose trial ends in a
failure the planner could have seen coming (``collision`` for the floating hand; with the arm
also ``unreachable``, ``no_path``, ``arm_collision``) is planned again from fresh prior draws,
at most ``max_recomputes`` times; success is reported at the first try and after recomputing.
The geometric baseline is deterministic and gets one try.

Per cell (object set x method): the success rate with its 95% Wilson interval
(:func:`wilson_interval`), the outcome reasons, the planning time (median and 90th percentile,
first attempts). Calibration: for every planned grasp and for ``calibration_grasps`` random
prior draws per scene, the predicted :math:`p(S{=}1 \mid h, V)`
(:meth:`GraspPlanner.success_probability`) against the realised outcome (a reliability plot).

Resuming: each scene's record is written to ``out/scenes/<seed>.json`` when done and read back
when the evaluation is run again with the same config and model.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from simulators.grasping.data.shards import scene_seed, write_json_atomic
from simulators.grasping.planning import PlanConfig, geometric_grasp, scene_context
from simulators.grasping.simulator import GraspSimulator

__all__ = [
    "EVAL_METHODS",
    "EvalConfig",
    "evaluate_planner",
    "summarize_evaluation",
    "wilson_interval",
    "paired_difference",
    "reliability",
    "format_results",
    "plot_reliability",
    "write_report",
]

EVAL_METHODS = ("map", "mle", "best_of_prior", "prior", "geometric")
RECOMPUTE_ON = ("collision", "unreachable", "no_path", "arm_collision")
NAMES = {
    "map": "MAP (r x prior)",
    "mle": "MLE (r only)",
    "best_of_prior": "best of prior by r",
    "prior": "random prior draw",
    "geometric": "geometric baseline",
}


@dataclass(frozen=True)
class EvalConfig:
    """An evaluation: which scenes, which methods, the planning protocol.

    Args:
        object_set: the simulator's object set.
        num_scenes: scene seeds tried (scenes with no object or no feasible grasp are skipped
            and counted).
        seed: base seed, scene j is ``scene_seed(seed, j)``.
        methods: a subset of :data:`EVAL_METHODS`.
        max_recomputes: replans after a failure the planner could have foreseen.
        calibration_grasps: random prior draws simulated per scene for the reliability plot.
        arm: None (the floating hand) or ``"ur5"``.
        plan: the planning protocol.
        reach_aware: with the arm, the learned methods plan with its reach: they pass
            ``feasible = cell.feasibility(h) == "ok"`` (IK and a path, no physics) to
            :meth:`~simulators.grasping.planning.GraspPlanner.plan_context`.
    """

    object_set: str = "test"
    num_scenes: int = 200
    seed: int = 1000
    methods: tuple[str, ...] = EVAL_METHODS
    max_recomputes: int = 3
    calibration_grasps: int = 16
    arm: str | None = None
    plan: PlanConfig = field(default_factory=PlanConfig)
    reach_aware: bool = False

    def __post_init__(self) -> None:
        bad = [m for m in self.methods if m not in EVAL_METHODS]
        if bad or not self.methods:
            raise ValueError(f"methods must be a non-empty subset of {EVAL_METHODS}, got {bad}")
        if self.num_scenes < 1 or self.max_recomputes < 0 or self.calibration_grasps < 0:
            raise ValueError("num_scenes must be >= 1, max_recomputes, calibration_grasps >= 0")
        if self.reach_aware and self.arm is None:
            raise ValueError("reach_aware needs an arm (arm='ur5')")


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    r"""The Wilson score interval of a binomial proportion (95% for the default ``z``):
    :math:`\frac{\hat p + z^2/2n \pm z \sqrt{\hat p(1-\hat p)/n + z^2/4n^2}}{1 + z^2/n}`;
    ``(0, 1)`` for ``n = 0``."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


PAIRS = (
    ("map", "best_of_prior"),
    ("map", "mle"),
    ("mle", "best_of_prior"),
    ("best_of_prior", "geometric"),
    ("geometric", "prior"),
)


def paired_difference(
    records: Sequence[dict], a: str, b: str, key: str = "final", z: float = 1.959964
) -> dict:
    r"""Success of method ``a`` minus method ``b`` on the same scenes (both planned on each).

    With :math:`n` scenes, :math:`w` where only ``a`` succeeds and :math:`l` where only ``b``
    does, the difference is :math:`\hat d = (w - l) / n` with the paired (Wald) interval
    :math:`\hat d \pm z \sqrt{(w + l - n \hat d^2)} / n`, and McNemar's exact two-sided
    p-value, :math:`2 P(X \le \min(w, l))` for :math:`X \sim \mathrm{Bin}(w + l, 1/2)`.
    Paired, the comparison is far sharper than two separate intervals: the scenes' difficulty
    cancels. ``key``: ``"first"`` (first try) or ``"final"`` (after recomputing)."""
    pairs = [(r[a][key], r[b][key]) for r in records if a in r and b in r]
    n = len(pairs)
    wins = sum(x and not y for x, y in pairs)
    losses = sum(y and not x for x, y in pairs)
    if n == 0:
        return {"n": 0, "wins": 0, "losses": 0, "difference": None, "ci": None, "p_value": None}
    d = (wins - losses) / n
    half = z * math.sqrt(max(wins + losses - n * d * d, 0.0)) / n
    k, m = min(wins, losses), wins + losses
    tail = sum(math.comb(m, i) for i in range(k + 1)) / 2**m if m else 1.0
    return {"n": n, "wins": wins, "losses": losses, "difference": d,
            "ci": (d - half, d + half), "p_value": min(1.0, 2 * tail)}  # fmt: skip


def _with_defaults(stored: dict) -> dict:
    """A stored ``eval_config.json`` with the fields it predates (added to ``EvalConfig`` or
    ``PlanConfig`` since) at their defaults, which is what it was run with."""
    defaults = json.loads(json.dumps(asdict(EvalConfig())))
    config = {**{k: v for k, v in defaults.items() if k != "num_scenes"}, **stored["config"]}
    config["plan"] = {**defaults["plan"], **stored["config"].get("plan", {})}
    return {**stored, "config": config}


def _attempt(
    sim, planner, scene, context, method: str, seed: int, reach_aware: bool = False
) -> dict:
    start, cpu = time.perf_counter(), time.process_time()
    if method == "geometric":
        h = geometric_grasp(scene.volume)
    else:
        feasible = None
        if reach_aware and sim.cell is not None:
            sim.cell.set_scene(scene.latent, scene.fine_volume)  # (a no-op when current)
            feasible = lambda h: sim.cell.feasibility(h) == "ok"  # noqa: E731
        h = planner.plan_context(context, method, seed, feasible).h
    seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
    outcome = sim.simulate(h, scene)
    return {
        "h": h.tolist(),
        "log_r": float(planner.log_ratio(h, context)),
        "p_success": float(planner.success_probability(h, context)),
        "reason": outcome.reason,
        "seconds": seconds,
        "cpu_seconds": cpu,
    }


def _evaluate_scene(sim, planner, scene, config: EvalConfig) -> dict:
    context = scene_context(scene)
    record = {"seed": scene.seed, "object": scene.latent.object_name, "status": "ok"}
    for method in config.methods:
        attempts = []
        tries = 1 if method == "geometric" else config.max_recomputes + 1
        for attempt in range(tries):
            a = _attempt(sim, planner, scene, context, method, scene.seed * 10 + attempt,
                         config.reach_aware)  # fmt: skip
            attempts.append(a)
            if a["reason"] not in RECOMPUTE_ON:
                break
        record[method] = {
            "attempts": attempts,
            "first": attempts[0]["reason"] == "success",
            "final": attempts[-1]["reason"] == "success",
        }
    if config.calibration_grasps:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(scene.seed)
            hs = sim.prior(scene).sample((config.calibration_grasps,)).double().numpy()
        outcomes = sim.simulate_many(hs, scene)
        record["calibration"] = {
            "p_success": planner.success_probability(hs, context).tolist(),
            "success": [bool(o.success) for o in outcomes],
        }
    return record


def evaluate_planner(
    planner,
    config: EvalConfig | None = None,
    out: str | os.PathLike | None = None,
    model_id: str | None = None,
    show_progress: bool = True,
) -> dict:
    """Plan and simulate grasps on ``config.num_scenes`` unseen scenes (module docstring).

    Args:
        planner: a :class:`~simulators.grasping.planning.GraspPlanner` (its ``config`` is
            replaced by ``config.plan``).
        out: folder for the per-scene records and ``results.json`` (resumed when it holds the
            same config, up to ``num_scenes``, and ``model_id``).
        model_id: names the model in ``out/eval_config.json`` (e.g. its folder).

    Returns:
        ``{"config", "scenes": [records], "summary"}``.
    """
    from tqdm.auto import tqdm

    config = config or EvalConfig()
    planner.config = config.plan
    cache = None
    if out is not None:
        cache = Path(out) / "scenes"
        cache.mkdir(parents=True, exist_ok=True)
        meta = Path(out) / "eval_config.json"
        # Scene j is the same whatever the number of scenes: a longer (or shorter) run of the
        # same evaluation reuses the records.
        same = {k: v for k, v in asdict(config).items() if k != "num_scenes"}
        wanted = json.loads(json.dumps({"config": same, "model": model_id}))
        if meta.is_file() and _with_defaults(json.loads(meta.read_text())) != wanted:
            raise ValueError(
                f"{str(out)!r} holds an evaluation with another config or model; use another "
                "--out or delete it"
            )
        write_json_atomic(meta, wanted)
    records = []
    with GraspSimulator(config.object_set, arm=config.arm) as sim:
        for j in tqdm(range(config.num_scenes), desc=f"evaluating {config.object_set}",
                      unit="scene", disable=not show_progress):  # fmt: skip
            seed = scene_seed(config.seed, j)
            path = None if cache is None else cache / f"{seed}.json"
            if path is not None and path.is_file():
                records.append(json.loads(path.read_text()))
                continue
            try:
                record = _evaluate_scene(sim, planner, sim.sample_scene(seed), config)
            except ValueError as err:  # no object in V, or no feasible grasp in the prior
                record = {"seed": seed, "status": "skipped", "reason": str(err)[:200]}
            if path is not None:
                write_json_atomic(path, record)
            records.append(record)
    results = {
        "config": asdict(config),
        "scenes": records,
        "summary": summarize_evaluation(records, config.methods),
    }
    if out is not None:
        write_json_atomic(Path(out) / "results.json", results)
    return results


def summarize_evaluation(records: Sequence[dict], methods: Sequence[str] = EVAL_METHODS) -> dict:
    """Per method: ``n``, successes and rates with Wilson intervals at the first try and after
    recomputing, final outcome reasons, attempts, planning time median / p90; and the
    reliability bins (:func:`reliability`)."""
    done = [r for r in records if r.get("status", "ok") == "ok"]
    summary: dict = {"scenes": len(done), "skipped": len(records) - len(done), "methods": {}}
    for method in methods:
        rows = [r[method] for r in done if method in r]
        n = len(rows)
        first = sum(r["first"] for r in rows)
        final = sum(r["final"] for r in rows)
        seconds = [r["attempts"][0]["seconds"] for r in rows]
        # CPU time of the planning process (records written before it was kept have none)
        cpu = [r["attempts"][0].get("cpu_seconds") for r in rows]
        cpu = cpu if n and None not in cpu else None
        summary["methods"][method] = {
            "n": n,
            "first_successes": first,
            "first_rate": first / n if n else None,
            "first_ci": wilson_interval(first, n),
            "final_successes": final,
            "final_rate": final / n if n else None,
            "final_ci": wilson_interval(final, n),
            "mean_attempts": float(np.mean([len(r["attempts"]) for r in rows])) if n else None,
            "first_reasons": dict(Counter(r["attempts"][0]["reason"] for r in rows)),
            "final_reasons": dict(Counter(r["attempts"][-1]["reason"] for r in rows)),
            "plan_seconds_median": float(np.median(seconds)) if n else None,
            "plan_seconds_p90": float(np.percentile(seconds, 90)) if n else None,
            "plan_cpu_seconds_median": None if cpu is None else float(np.median(cpu)),
            "plan_cpu_seconds_p90": None if cpu is None else float(np.percentile(cpu, 90)),
            "mean_p_success": float(np.mean([r["attempts"][0]["p_success"] for r in rows]))
            if n
            else None,
        }
    summary["paired"] = {
        f"{a}-{b}": paired_difference(done, a, b) for a, b in PAIRS if a in methods and b in methods
    }
    summary["reliability"] = reliability(done, methods)
    return summary


def reliability(records: Sequence[dict], methods: Sequence[str], bins: int = 10) -> dict:
    """Predicted p(S=1 | h, V) against realised success, in ``bins`` equal bins on [0, 1]:
    ``{"prior_draws": [...], "planned": [...]}``, each bin ``{low, high, n, mean_p, rate}``
    (planned: the first attempts of the model's methods)."""

    def table(pairs: list[tuple[float, bool]]) -> list[dict]:
        out = []
        edges = np.linspace(0, 1, bins + 1)
        p = np.array([a for a, _ in pairs], dtype=float)
        s = np.array([b for _, b in pairs], dtype=float)
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            sel = (p >= lo) & ((p < hi) | (hi == 1.0))
            k = int(sel.sum())
            out.append({"low": float(lo), "high": float(hi), "n": k,
                        "mean_p": float(p[sel].mean()) if k else None,
                        "rate": float(s[sel].mean()) if k else None})  # fmt: skip
        return out

    draws = [
        (p, s)
        for r in records
        if "calibration" in r
        for p, s in zip(r["calibration"]["p_success"], r["calibration"]["success"], strict=True)
    ]
    planned = [
        (r[m]["attempts"][0]["p_success"], r[m]["attempts"][0]["reason"] == "success")
        for r in records
        for m in methods
        if m in r and m in ("map", "mle", "best_of_prior")
    ]
    return {"prior_draws": table(draws), "planned": table(planned)}


def _cpu(s: dict) -> str:
    """The planning's CPU time for a table cell, where the records kept it."""
    if s.get("plan_cpu_seconds_median") is None:
        return ""
    return f" (CPU {s['plan_cpu_seconds_median']:.2f} / {s['plan_cpu_seconds_p90']:.2f})"


def format_results(summary: dict, title: str = "") -> str:
    """A markdown table of :func:`summarize_evaluation`'s output."""
    lines = [title] if title else []
    lines += [
        "| method | n | success, 1st try (95% CI) | success, <= 3 recomputes (95% CI) | "
        "final outcomes | plan s (median / p90) |",
        "|---|---|---|---|---|---|",
    ]
    for method, s in summary["methods"].items():
        if not s["n"]:
            continue
        reasons = ", ".join(f"{k} {v}" for k, v in sorted(s["final_reasons"].items()))
        lines.append(
            f"| {NAMES.get(method, method)} | {s['n']} | {s['first_rate']:.1%} "
            f"({s['first_ci'][0]:.0%}-{s['first_ci'][1]:.0%}) | {s['final_rate']:.1%} "
            f"({s['final_ci'][0]:.0%}-{s['final_ci'][1]:.0%}) | {reasons} | "
            f"{s['plan_seconds_median']:.2f} / {s['plan_seconds_p90']:.2f}{_cpu(s)} |"
        )
    lines.append(
        f"\n{summary['scenes']} scenes evaluated, {summary['skipped']} skipped (no object in V "
        "or no feasible grasp)."
    )
    paired = {k: v for k, v in summary.get("paired", {}).items() if v["n"]}
    if paired:
        lines += [
            "\nPaired on the same scenes (after recomputing): A wins where only A succeeds.\n",
            "| A - B | n | A wins / B wins | difference (95% CI) | McNemar p |",
            "|---|---|---|---|---|",
        ]
        for k, v in paired.items():
            a, b = k.split("-")
            lines.append(
                f"| {NAMES.get(a, a)} - {NAMES.get(b, b)} | {v['n']} | {v['wins']} / "
                f"{v['losses']} | {v['difference']:+.1%} ({v['ci'][0]:+.1%} to "
                f"{v['ci'][1]:+.1%}) | {v['p_value']:.2g} |"
            )
    return "\n".join(lines)


def plot_reliability(summaries: dict[str, dict], path: str | os.PathLike) -> Path:
    """Reliability plot: predicted p(S=1 | h, V) against the realised success rate per bin,
    one line per object set for the planned grasps and for random prior draws (markers sized
    by the bin's count). ``summaries``: object set -> :func:`summarize_evaluation` output."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4.5), sharey=True)
    for ax, kind, title in zip(axes, ("planned", "prior_draws"),
                               ("planned grasps (MAP, MLE, best of prior)", "random prior draws"),
                               strict=True):  # fmt: skip
        ax.plot([0, 1], [0, 1], color="grey", lw=1, ls="--", label="calibrated")
        for name, summary in summaries.items():
            bins = [b for b in summary["reliability"][kind] if b["n"]]
            if not bins:
                continue
            x = [b["mean_p"] for b in bins]
            y = [b["rate"] for b in bins]
            ax.plot(x, y, marker="o", label=name)
            ax.scatter(x, y, s=[min(300, 8 + b["n"] / 2) for b in bins], alpha=0.3)
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.set_xlabel("predicted p(S=1 | h, V)")
        ax.set_title(title, fontsize=10)
        ax.legend(fontsize=8, loc="upper left")
    axes[0].set_ylabel("realised success rate")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_report(
    results: dict[str, dict],
    folder: str | os.PathLike,
    name: str = "grasp_evaluation",
    header: str = "",
) -> dict[str, Path]:
    """Write ``<name>.json`` (configs and summaries per object set), ``<name>.md`` (one table
    per object set) and ``<name>_reliability.png`` to ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    summaries = {k: r["summary"] for k, r in results.items()}
    payload = {k: {"config": r["config"], "summary": r["summary"]} for k, r in results.items()}
    paths = {
        "json": folder / f"{name}.json",
        "md": folder / f"{name}.md",
        "plot": folder / f"{name}_reliability.png",
    }
    write_json_atomic(paths["json"], payload)
    parts = [header] if header else []
    for key, summary in summaries.items():
        parts.append(format_results(summary, f"### {key}\n"))
    parts.append(f"\nReliability plot: {paths['plot'].name}")
    paths["md"].write_text("\n\n".join(parts) + "\n")
    plot_reliability(summaries, paths["plot"])
    return paths
