"""The noise floor of the trial's labels: how many flip when h moves by a micrometre?

A grasp trial is a chaotic map from (h, z) to an outcome: contacts open and close, a finger
catches an edge or slips past it, and a change far below any physical tolerance can turn one
into the other. Then no refinement of the numerics can agree with its reference on more labels
than the trial agrees with itself under such a change, and label agreement stops measuring the
numerics. This script measures that floor. On the pairs of ``trial_pairs.py`` (test scenes;
prior draws and grasps planned by the shipped model), each trial runs h and h moved by
``eps``: the position by ``eps`` metres along a random direction and the orientation by
``eps`` radians about a random axis (the same random directions for every ``eps``; seed 0).
Per numerics and ``eps``: the share of pairs whose label flips (prior draws and planned grasps
apart, 95% Wilson intervals), and the success rates with and without the move.

The default trial runs at every ``--eps``; the reference (1/960 s, 150 iterations) at the
smallest, on the first ``--reference-pairs`` (none with ``--reference-pairs 0``). Trials are
cached in ``runs/trial_convergence/`` (the unmoved ones are those of ``trial_convergence.py``'s
candidates). Writes benchmarks/results/trial_chaos.{json,md}; the rows of the file before that
this run does not measure (another trial, or another eps) are kept, each with the trial it
names, so a former default's floor stays beside the current one's. Run:

    .venv/bin/python benchmarks/trial_chaos.py [--pairs 520] [--eps 1e-6 1e-5 1e-4] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from map_replays import nudged
from trial_convergence import DEFAULT, REFERENCE, candidate_name, label, load_cache, run_candidates
from trial_pairs import load_pairs

from simulators.grasping.results import wilson_interval

RESULTS = Path(__file__).parent / "results"
RULE = "slip"  # the default trial's success rule (TrialConfig.max_speed = inf)


def moved(pairs: list[dict], eps: float, seed: int = 0) -> list[dict]:
    """``pairs`` with each h moved by ``eps`` m along a random direction and turned by ``eps``
    rad about a random axis (the directions depend on ``seed`` alone, not on ``eps``)."""
    rng = np.random.default_rng(seed)
    return [{**pair, "h": nudged(pair["h"], eps, rng)} for pair in pairs]


def _flips(base: dict, other: dict, pairs: list[dict], kind: str) -> dict:
    idx = [i for i in sorted(set(base) & set(other)) if pairs[i]["kind"] == kind]
    flips = sum(label(base[i], RULE) != label(other[i], RULE) for i in idx)
    return {
        "pairs": len(idx),
        "flips": flips,
        "rate": flips / len(idx) if idx else float("nan"),
        "ci": wilson_interval(flips, len(idx)),
        "success_unmoved": float(np.mean([label(base[i], RULE) for i in idx])),
        "success_moved": float(np.mean([label(other[i], RULE) for i in idx])),
    }


def _kept_rows(rows: list[dict]) -> list[dict]:
    """The rows of the results file before this run (same rule) that ``rows`` do not remeasure."""
    path = RESULTS / "trial_chaos.json"
    if not path.is_file():
        return []
    before = json.loads(path.read_text())
    if before.get("rule") != RULE:
        return []
    new = {(row["trial"], row["eps"]) for row in rows}
    return [row for row in before["rows"] if (row["trial"], row["eps"]) not in new]


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--pairs", type=int, default=520)
    p.add_argument("--eps", type=float, nargs="+", default=[1e-6, 1e-5, 1e-4])
    p.add_argument("--reference-pairs", type=int, default=520, help="the reference's pairs")
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args(argv)
    pairs = load_pairs()[: args.pairs]
    model, numerics = DEFAULT
    if args.pairs < 1 or args.reference_pairs < 0:
        raise SystemExit("--pairs must be >= 1 and --reference-pairs >= 0")
    runs = [(numerics, eps) for eps in args.eps]
    if args.reference_pairs:
        runs.append((REFERENCE, min(args.eps)))
    bases = {n: candidate_name(model, n) for n in dict.fromkeys(n for n, _ in runs)}
    run_candidates([(bases[n], model, n, False) for n in bases], pairs, args.workers)
    rows = []
    for n, eps in runs:
        name = f"{bases[n]} moved {eps:g}"
        some = len(pairs) if n == numerics else min(len(pairs), args.reference_pairs)
        run_candidates([(name, model, n, False)], moved(pairs, eps)[:some], args.workers)
        base, other = load_cache(bases[n]), load_cache(name)
        rows.append({"trial": bases[n], "eps": eps,
                     "prior": _flips(base, other, pairs, "prior"),
                     "planned": _flips(base, other, pairs, "planned")})  # fmt: skip
    rows = _kept_rows(rows) + rows
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "trial_chaos.json").write_text(json.dumps({"rule": RULE, "rows": rows}, indent=2))
    lines = [
        "# The noise floor of the trial's labels (benchmarks/trial_chaos.py)",
        "",
        "(h, z) pairs of `trial_pairs.py` (test scenes; prior draws and grasps planned by the "
        "shipped model; each cell counts its pairs). Each trial runs h and h moved by eps (m "
        "along a random direction, and rad about a random axis); a flip is a pair whose label "
        "(success or not) differs. 95% Wilson intervals. The current default trial is "
        f"{candidate_name(model, numerics)}; the rows of other trials are kept from earlier "
        "runs.",
        "",
        "| trial | eps | flips, prior draws | flips, planned grasps | success unmoved / moved "
        "(prior; planned) |",
        "|---|---|---|---|---|",
    ]
    for row in rows:
        cells = []
        for kind in ("prior", "planned"):
            f = row[kind]
            cells.append(f"{f['rate']:.1%} ({f['flips']}/{f['pairs']}; "
                         f"{f['ci'][0]:.1%}-{f['ci'][1]:.1%})")  # fmt: skip
        rates = "; ".join(f"{row[k]['success_unmoved']:.1%} / {row[k]['success_moved']:.1%}"
                          for k in ("prior", "planned"))  # fmt: skip
        lines.append(f"| {row['trial']} | {row['eps']:g} | {cells[0]} | {cells[1]} | {rates} |")
    (RESULTS / "trial_chaos.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
