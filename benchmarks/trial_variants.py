"""Cheaper variants of the default trial, held to its convergence standard.

A variant is the default trial (``trial_convergence.DEFAULT``: the "torque" model at 1/480 s and
150 solver iterations) with a few ``TrialConfig`` fields changed (``trial_convergence.VARIANTS``,
e.g. fewer solver iterations during the lift and the hold than during the closing). On the same
(h, z) pairs as ``trial_convergence.py``, and against the same reference (the default's model at
1/960 s and 150 iterations, read from that study's cache), each variant and the default get:

- agreement with the reference's labels, on prior draws and on planned grasps, under each
  success rule of the study;
- CPU ms per trial of the worker (``time.process_time``; the default's comes from the study's
  cache, an earlier run) and, the figure to compare, the CPU ratio to the default timed side
  by side on the first ``--side-by-side`` pairs (``trial_convergence.side_by_side``: both
  trials interleaved in one process, so the load of the machine weighs on both alike);
- creep (median object displacement in the hand over the hold, mm/s).

A variant can replace the default only if its agreement stays at or above the default's target
(the reference's own agreement with its refinement, minus 2 points; see ``trial_convergence``),
and it changes the trial version: the labels of the committed datasets would start over. Writes
``benchmarks/results/trial_variants.{json,md}``.

    python benchmarks/trial_variants.py [--pairs 520] [--workers 2]
"""

# ruff: noqa: E402
import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse

from heldout_scores import save_results
from trial_convergence import (
    DEFAULT,
    REFERENCE,
    RULES,
    VARIANTS,
    candidate_name,
    load_cache,
    run_candidates,
    side_by_side,
    summarise,
)
from trial_pairs import load_pairs


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--pairs", type=int, default=520)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--side-by-side", type=int, default=60, help="pairs timed side by side")
    p.add_argument("--variants", nargs="*", default=list(VARIANTS), choices=list(VARIANTS))
    args = p.parse_args()
    pairs = load_pairs()[: args.pairs]
    model, numerics = DEFAULT
    reference = load_cache(candidate_name(model, REFERENCE))
    if len(set(range(len(pairs))) - set(reference)) > 0:
        raise SystemExit(
            f"the reference {candidate_name(model, REFERENCE)!r} has {len(reference)} of the "
            f"{len(pairs)} pairs cached: run trial_convergence.py --pairs {len(pairs)} first"
        )
    names = {"default": candidate_name(model, numerics)}
    names.update({v: candidate_name(v, numerics) for v in args.variants})
    run_candidates([(names[v], v if v != "default" else model, numerics, False)
                    for v in names], pairs, args.workers)  # fmt: skip
    rows = []
    for variant, name in names.items():
        records = load_cache(name)
        for rule in RULES:
            row = summarise(records, reference, pairs, rule)
            row.update(variant=variant, candidate=name, rule=rule,
                       fields=VARIANTS.get(variant, {}))  # fmt: skip
            rows.append(row)
    ratio = {"default": 1.0}
    for v in args.variants:
        timed = side_by_side(DEFAULT, (v, numerics), pairs, args.side_by_side)
        ratio[v] = timed[names[v]]["cpu_ms"] / timed[names["default"]]["cpu_ms"]
    for r in rows:
        r["cpu_ratio"] = ratio[r["variant"]]
    lines = [
        "# Variants of the default trial (benchmarks/trial_variants.py)",
        "",
        f"{len(pairs)} pairs of trial_convergence.py (half prior draws, half planned grasps), "
        f"against the reference {candidate_name(model, REFERENCE)!r}. CPU ms: the worker's, "
        "on a shared machine (the default's from an earlier run); x default: the two timed "
        f"side by side in one process on {args.side_by_side} pairs.",
        "",
        "| trial | rule | agreement, prior | agreement, planned | CPU ms / trial | x default "
        "| creep, mm/s | successes |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['variant']} ({r['candidate']}) | {r['rule']} | {r['agreement_prior']:.1%} | "
            f"{r['agreement_planned']:.1%} | {r['cpu_ms']:.0f} | {r['cpu_ratio']:.2f} | "
            f"{r['creep_mm_s']:.2f} | {r['successes']} |"
        )
    payload = {"pairs": len(pairs), "reference": candidate_name(model, REFERENCE), "rows": rows}
    save_results("trial_variants", payload, lines)


if __name__ == "__main__":
    main()
