"""Two models' evaluations paired on the same scenes: does the new model plan better grasps?

Each ``--runs`` folder holds the per-scene records of one ``sbi-grasp evaluate --out`` run
(``results.json``). Two runs of the same object set, scene seeds, protocol and trial differ
only in the model. For every method that both ran, on the scenes where both planned, this
prints the success of each model and the paired difference of the first minus the second.
It gives the difference at the first try and after recomputing, with its 95% interval and
McNemar's p (``results.paired_difference``). Paired, the comparison is far sharper than two
separate intervals, because the scenes' difficulty cancels.

Writes ``benchmarks/results/<name>.{json,md}``:

    python benchmarks/compare_evaluations.py --runs runs/eval-new runs/eval-shipped \\
        --labels new shipped --name compare_new_shipped
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from heldout_scores import save_results

from simulators.grasping.results import NAMES, paired_difference

#: The evaluation fields that must agree for two runs to be paired (the model may differ).
SAME = ("object_set", "seed", "max_recomputes", "arm", "plan", "reach_aware")


def load_run(folder: Path) -> dict:
    """``results.json`` of an evaluation folder, with a clear error when it is missing."""
    path = folder / "results.json"
    if not path.is_file():
        raise SystemExit(f"{str(folder)!r} holds no results.json of `sbi-grasp evaluate --out`")
    return json.loads(path.read_text())


def check_paired(a: dict, b: dict, keys: tuple[str, ...] = SAME) -> None:
    """Stop unless the two runs agree in ``keys`` of their config and in their trial."""
    for key in keys:
        if a["config"].get(key) != b["config"].get(key):
            raise SystemExit(f"the runs differ in {key!r}: they are not paired evaluations")
    if a["summary"].get("trial_version") != b["summary"].get("trial_version"):
        raise SystemExit("the runs were simulated by different trials: not paired")


def compare(a: dict, b: dict) -> dict:
    """Per method run by both: n, the two success rates and the paired differences a - b
    (``"first"`` and ``"final"``), on the scenes both planned."""
    check_paired(a, b)
    ok_b = {r["seed"]: r for r in b["scenes"] if r["status"] == "ok"}
    out = {}
    for method in a["config"]["methods"]:
        if method not in b["config"]["methods"]:
            continue
        pairs = [
            {"a": ra[method], "b": ok_b[ra["seed"]][method]}
            for ra in a["scenes"]
            if ra["status"] == "ok" and ra["seed"] in ok_b
        ]
        row = {"n": len(pairs)}
        for key in ("first", "final"):
            row[key] = {
                "a": sum(p["a"][key] for p in pairs) / max(len(pairs), 1),
                "b": sum(p["b"][key] for p in pairs) / max(len(pairs), 1),
                "paired": paired_difference(pairs, "a", "b", key=key),
            }
        out[method] = row
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--runs", nargs=2, type=Path, required=True, help="two evaluate --out folders")
    p.add_argument("--labels", nargs=2, required=True, help="names of the two models")
    p.add_argument("--name", default="compare_evaluations")
    args = p.parse_args()
    a, b = (load_run(f) for f in args.runs)
    rows = compare(a, b)
    la, lb = args.labels
    config = a["config"]
    recomputes = config.get("max_recomputes", 3)  # (both runs': check_paired)
    lines = [
        f"# {la} against {lb}, paired (benchmarks/compare_evaluations.py)",
        "",
        f"Object set `{config['object_set']}`, scenes from seed {config['seed']}, "
        f"{'the UR5 arm' if config['arm'] else 'floating hand'}"
        f"{' planning with its reach' if config['reach_aware'] else ''}, trial "
        f"`{a['summary'].get('trial_version')}`. A wins where only A's grasp succeeds.",
        "",
        f"| method | try | n | {la} | {lb} | {la} wins / {lb} wins | difference (95% CI) "
        "| McNemar p |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for method, row in rows.items():
        for key, label in (("first", "first"), ("final", f"<= {recomputes} recomputes")):
            d = row[key]["paired"]
            if d["difference"] is None:
                continue
            lo, hi = d["ci"]
            lines.append(
                f"| {NAMES[method]} | {label} | {row['n']} | {100 * row[key]['a']:.1f}% "
                f"| {100 * row[key]['b']:.1f}% | {d['wins']} / {d['losses']} "
                f"| {100 * d['difference']:+.1f}% ({100 * lo:+.1f}% to {100 * hi:+.1f}%) "
                f"| {d['p_value']:.2g} |"
            )
    payload = {"runs": [str(f) for f in args.runs], "labels": args.labels, "rows": rows}
    save_results(args.name, payload, lines)


if __name__ == "__main__":
    main()
