r"""The figures of an evaluation (``sbi-grasp evaluate``'s records): success rates with
Wilson intervals, paired comparisons of two methods on the same scenes, reliability of the
predicted success, and the report files (JSON, a markdown table, a reliability plot).

A scene's record (:mod:`simulators.grasping.evaluate`) holds, per method, its attempts (reason,
planning time, predicted :math:`p(S{=}1 \mid h, V)`) and whether the first and the final
attempt succeeded; the summaries here read nothing else.
"""

from __future__ import annotations

import math
import os
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from simulators.grasping.data.shards import write_json_atomic
from simulators.grasping.model.calibration import reliability_table

__all__ = [
    "EVAL_METHODS",
    "PLANNING_METHODS",
    "summarize_evaluation",
    "wilson_interval",
    "paired_difference",
    "reliability",
    "format_results",
    "format_reliability",
    "MIN_BIN",
    "plot_reliability",
    "write_report",
]

#: The methods an evaluation compares: the model's (MAP, MLE, the best prior draw by r), a
#: random prior draw and the geometric baseline.
EVAL_METHODS = ("map", "mle", "best_of_prior", "prior", "geometric")
#: The methods whose grasp the planner chose (their predicted success is the calibrated one).
PLANNING_METHODS = ("map", "mle", "best_of_prior")
NAMES = {
    "map": "MAP (r x prior)",
    "mle": "MLE (r only)",
    "best_of_prior": "best of prior by r",
    "prior": "random prior draw",
    "geometric": "geometric baseline",
}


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
    :math:`\hat d \pm z \sqrt{(w + l - n \hat d^2)} / n` (clipped to [-1, 1]), and McNemar's
    exact two-sided p-value, :math:`2 P(X \le \min(w, l))` for :math:`X \sim \mathrm{Bin}(w +
    l, 1/2)`. Paired, the comparison is far sharper than two separate intervals: the scenes'
    difficulty cancels. ``key``: ``"first"`` (first try) or ``"final"`` (after recomputing)."""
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
    ci = (max(-1.0, d - half), min(1.0, d + half))  # a difference of rates lies in [-1, 1]
    return {"n": n, "wins": wins, "losses": losses, "difference": d,
            "ci": ci, "p_value": min(1.0, 2 * tail)}  # fmt: skip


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
        return reliability_table([a for a, _ in pairs], [b for _, b in pairs], bins)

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
        if m in r and m in PLANNING_METHODS
    ]
    return {"prior_draws": table(draws), "planned": table(planned)}


def _cpu(s: dict) -> str:
    """The planning's CPU time for a table cell, where the records kept it."""
    if s.get("plan_cpu_seconds_median") is None:
        return ""
    return f" (CPU {s['plan_cpu_seconds_median']:.2f} / {s['plan_cpu_seconds_p90']:.2f})"


def format_results(summary: dict, title: str = "") -> str:
    """A markdown table of :func:`summarize_evaluation`'s output (with the evaluation's
    ``max_recomputes``, where the summary records it)."""
    lines = [title] if title else []
    most = summary.get("max_recomputes")
    after = "after recomputes" if most is None else f"<= {most} recomputes"
    lines += [
        f"| method | n | success, 1st try (95% CI) | success, {after} (95% CI) | "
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
        + (f" Trial {summary['trial_version']}." if "trial_version" in summary else "")
    )
    lines += format_reliability(summary)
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


#: The fewest grasps in a bin for its calibration to be judged (a bin of 30 at p = 0.9 has a
#: standard error of 0.055 on its rate).
MIN_BIN = 30


def format_reliability(summary: dict, min_count: int = MIN_BIN) -> list[str]:
    """Markdown lines on the calibration of the planned grasps (first tries): per bin of
    predicted p with at least ``min_count`` grasps, the mean prediction against the realised
    rate, and the largest gap among them; none when no bin is that full."""
    bins = [b for b in summary.get("reliability", {}).get("planned", []) if b["n"] >= min_count]
    if not bins:
        return []
    gaps = [b["mean_p"] - b["rate"] for b in bins]
    lines = [
        f"\nCalibration of the planned grasps (first tries), bins of >= {min_count} grasps:\n",
        "| predicted p | grasps | mean prediction | realised | prediction - realised |",
        "|---|---|---|---|---|",
    ]
    for b, gap in zip(bins, gaps, strict=True):
        lines.append(
            f"| {b['low']:.1f}-{b['high']:.1f} | {b['n']} | {b['mean_p']:.3f} | {b['rate']:.3f} "
            f"| {gap:+.3f} |"
        )
    lines.append(f"\nLargest gap: {max(gaps, key=abs):+.3f}.")
    return lines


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
