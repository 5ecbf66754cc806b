"""Sim-to-sim transfer of planned grasps: do they still succeed when the solver is refined?

A model learns the trial that labelled its data, the quirks of that trial's numerics included.
What it learned about the physics survives a finer solver; what it learned about the solver
does not. On the test scenes z_j = scene_seed(1000, j) (the evaluation's), each model's MAP
grasp (floating hand, the evaluation's plan and seed, ``10 seed``) and one random prior draw
shared by all models run under two trials of the same hand:

- the hand's **default** trial, which labels the training data;
- its **reference**: the same trial at 1/960 s and 150 solver iterations, the converged trial
  of ``trial_convergence.py`` (one more halving of its step changes about 5% of its labels).

Per grasp kind (a model's MAP, the prior draw): the success under each trial with its Wilson
95% interval, the share of grasps whose label is the same under both, and the paired difference
default minus reference with McNemar's p. With several models, each pair of them is compared
on the same scenes under each trial (the paired difference of their MAP grasps' success).
Scenes with no object in V or no feasible grasp are skipped (as in the evaluation) and counted.

Each scene's grasps and outcomes are cached in ``runs/sim_transfer/<name>/<seed>.json``: a
killed run resumes, and a model added later only plans and simulates its own grasps. Writes
``benchmarks/results/<name>.{json,md}``:

    python benchmarks/sim_transfer.py --models shipped runs/robotiq-1000 --scenes 250
"""

# ruff: noqa: E402
import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np
import torch
from heldout_scores import save_results
from tqdm import tqdm

from simulators.grasping.context import scene_context
from simulators.grasping.data.shards import scene_seed, write_json_atomic
from simulators.grasping.hand.version import trial_version
from simulators.grasping.model.calibration import largest_gap, reliability_table
from simulators.grasping.model.files import pretrained_model_path
from simulators.grasping.planning import GraspPlanner
from simulators.grasping.results import paired_difference, wilson_interval
from simulators.grasping.simulator import GraspSimulator, SimulatorConfig

CACHE = Path(__file__).parent.parent / "runs" / "sim_transfer"
#: The reference numerics: (time step s, solver iterations) (``trial_convergence.REFERENCE``).
REFERENCE = (1 / 960, 150)
TRIALS = ("default", "reference")
PRIOR = "prior draw"


def model_folders(items: list[str], hand: str) -> dict[str, Path]:
    """``["shipped", "runs/x"]`` as ``{"shipped": <package folder>, "x": Path("runs/x")}``."""
    out = {}
    for item in items:
        folder = pretrained_model_path(hand) if item == "shipped" else Path(item)
        name = "shipped" if item == "shipped" else folder.name
        if name in out:
            raise SystemExit(f"two models named {name!r}: give folders with different names")
        out[name] = folder
    return out


def reference_config(sim: GraspSimulator) -> SimulatorConfig:
    """``sim``'s configuration with its trial at the reference numerics."""
    trial = dataclasses.replace(
        sim.config.trial, time_step=REFERENCE[0], solver_iterations=REFERENCE[1]
    )
    return dataclasses.replace(sim.config, trial=trial)


def scene_record(sims: dict, planners: dict[str, GraspPlanner], seed: int, record: dict) -> dict:
    """``record`` (the cached one, or ``{}``) completed with what it lacks: per kind (each
    model's name, :data:`PRIOR`) ``{"h", "default", "reference"}`` (the trials' outcome
    reasons), and for a model's grasp ``"p_success"``, the success its model predicts for it
    (``GraspPlanner.success_probability(planned=True)``: through the model's calibration map
    where it has one)."""
    if record.get("status") == "skipped":
        return record
    grasps = {k: dict(g) for k, g in record.get("grasps", {}).items()}
    missing = [k for k in (*planners, PRIOR) if k not in grasps]
    unpredicted = [k for k in planners if "p_success" not in grasps.get(k, {})]
    if not missing and not unpredicted:
        return record
    try:
        scene = sims["default"].sample_scene(seed)
        context = scene_context(scene)
        first = next(iter(planners.values()))
        plans = {
            k: (first.plan_context(context, "prior", 10 * seed) if k == PRIOR
                else planners[k].plan_context(context, "map", 10 * seed)).h
            for k in missing
        }  # fmt: skip
    except ValueError as err:  # no object in V, or no feasible grasp in the prior
        return {"seed": seed, "status": "skipped", "reason": str(err)[:200]}
    for k, h in plans.items():
        grasps[k] = {"h": h.tolist()}
        for trial in TRIALS:
            grasps[k][trial] = sims[trial].simulate(h, scene).reason
    for k in unpredicted:
        h = np.asarray(grasps[k]["h"])
        grasps[k]["p_success"] = float(planners[k].success_probability(h, context, planned=True))
    return {"seed": seed, "object": scene.latent.object_name, "status": "ok", "grasps": grasps}


def summarize(records: list[dict], kinds: list[str]) -> dict:
    """Per kind: n, success under each trial (rate and Wilson interval), label agreement, and
    the paired difference default minus reference."""
    ok = [r for r in records if r["status"] == "ok"]
    out = {}
    for kind in kinds:
        pairs = [
            {t: {"first": r["grasps"][kind][t] == "success"} for t in TRIALS}
            for r in ok
            if kind in r["grasps"]
        ]
        n = len(pairs)
        row = {"n": n}
        for t in TRIALS:
            s = sum(p[t]["first"] for p in pairs)
            row[t] = {"successes": s, "rate": s / n if n else None, "ci": wilson_interval(s, n)}
        same = sum(p["default"]["first"] == p["reference"]["first"] for p in pairs)
        row["agreement"] = same / n if n else None
        row["paired"] = paired_difference(pairs, "default", "reference", key="first")
        predicted = [r["grasps"][kind].get("p_success") for r in ok if kind in r["grasps"]]
        if predicted and None not in predicted:
            row["predicted"] = float(np.mean(predicted))
            for t in TRIALS:
                table = reliability_table(predicted, [p[t]["first"] for p in pairs])
                row[t]["reliability"] = table
                row[t]["largest_gap"] = largest_gap(table)
        out[kind] = row
    return out


def compare_models(records: list[dict], models: list[str]) -> list[dict]:
    """Each pair (a, b) of ``models``, under each trial: the paired difference of success of
    a's MAP grasp minus b's on the scenes where both planned."""
    ok = [r for r in records if r["status"] == "ok"]
    out = []
    for i, a in enumerate(models):
        for b in models[i + 1 :]:
            row = {"a": a, "b": b}
            for t in TRIALS:
                pairs = [
                    {m: {"first": r["grasps"][m][t] == "success"} for m in (a, b)}
                    for r in ok
                    if a in r["grasps"] and b in r["grasps"]
                ]
                row[t] = paired_difference(pairs, a, b, key="first")
            out.append(row)
    return out


def _difference(d: dict) -> str:
    if d["difference"] is None:
        return "-"
    lo, hi = d["ci"]
    return f"{100 * d['difference']:+.1f}% ({100 * lo:+.1f}% to {100 * hi:+.1f}%)"


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f}%"


def format_table(
    summary: dict,
    comparisons: list[dict],
    skipped: int,
    trials: dict[str, str],
    calibrated: dict[str, bool],
) -> list[str]:
    lines = [
        f"Trials: default `{trials['default']}`, reference `{trials['reference']}` "
        f"(1/{round(1 / REFERENCE[0])} s, {REFERENCE[1]} iterations).",
        "",
        "| grasp | n | success, default (95% CI) | success, reference (95% CI) | same label |"
        " default - reference (95% CI) | McNemar p |",
        "|---|---|---|---|---|---|---|",
    ]
    for kind, row in summary.items():
        cells = []
        for t in TRIALS:
            lo, hi = row[t]["ci"]
            cells.append(f"{_pct(row[t]['rate'])} ({100 * lo:.0f}%-{100 * hi:.0f}%)")
        d = row["paired"]
        diff = _difference(d)
        p = "-" if d["p_value"] is None else f"{d['p_value']:.2g}"
        name = kind if kind == PRIOR else f"MAP of {kind}"
        lines.append(
            f"| {name} | {row['n']} | {cells[0]} | {cells[1]} | {_pct(row['agreement'])} "
            f"| {diff} | {p} |"
        )
    lines += ["", f"{skipped} scenes skipped (no object in V or no feasible grasp)."]
    if comparisons:
        lines += [
            "",
            "Models paired on the same scenes (first try): A wins where only A's MAP grasp "
            "succeeds.",
            "",
            "| A - B | trial | n | A wins / B wins | difference (95% CI) | McNemar p |",
            "|---|---|---|---|---|---|",
        ]
        for row in comparisons:
            for t in TRIALS:
                d = row[t]
                p = "-" if d["p_value"] is None else f"{d['p_value']:.2g}"
                lines.append(
                    f"| {row['a']} - {row['b']} | {t} | {d['n']} | {d['wins']} / {d['losses']} "
                    f"| {_difference(d)} | {p} |"
                )
    predicted = {k: row for k, row in summary.items() if "predicted" in row}
    if predicted:
        lines += [
            "",
            "The success each model predicts for its MAP grasps (`success_probability(planned="
            "True)`: through its calibration map where it has one), against the realised "
            "success; the largest gap is over the bins of width 0.1 with at least 30 grasps.",
            "",
            "| model | calibration map | predicted (mean) | realised, default | largest gap, "
            "default | largest gap, reference |",
            "|---|---|---|---|---|---|",
        ]
        for kind, row in predicted.items():
            gaps = [row[t]["largest_gap"] for t in TRIALS]
            gaps = ["-" if g is None else f"{g:.3f}" for g in gaps]
            lines.append(
                f"| {kind} | {'yes' if calibrated[kind] else 'no (raw sigmoid)'} "
                f"| {_pct(row['predicted'])} | {_pct(row['default']['rate'])} "
                f"| {gaps[0]} | {gaps[1]} |"
            )
    return lines


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--models", nargs="+", default=["shipped"], help="folders, or 'shipped'")
    p.add_argument("--hand", default="robotiq_3f")
    p.add_argument("--set", default="test", help="object set")
    p.add_argument("--scenes", type=int, default=250, help="scene seeds tried")
    p.add_argument("--name", default="sim_transfer")
    args = p.parse_args()
    torch.set_num_threads(1)
    folders = model_folders(args.models, args.hand)
    planners = {k: GraspPlanner.load(f) for k, f in folders.items()}
    hands = {k: pl.network_config.hand for k, pl in planners.items()}
    if set(hands.values()) != {args.hand}:
        raise SystemExit(f"every model must be of the hand {args.hand!r}, got {hands}")
    cache = CACHE / args.name
    cache.mkdir(parents=True, exist_ok=True)
    default = GraspSimulator(args.set, hand=args.hand)
    sims = {"default": default, "reference": GraspSimulator(args.set, reference_config(default))}
    trials = {t: trial_version(sims[t].config.trial, hand=args.hand) for t in TRIALS}
    meta = cache / "trials.json"
    if meta.is_file() and json.loads(meta.read_text()) != {"set": args.set, **trials}:
        raise SystemExit(f"{str(cache)!r} holds records of other trials or objects: use --name")
    write_json_atomic(meta, {"set": args.set, **trials})
    records = []
    for j in tqdm(range(args.scenes), desc="transfer", unit="scene"):
        seed = scene_seed(1000, j)
        path = cache / f"{seed}.json"
        old = json.loads(path.read_text()) if path.is_file() else {}
        record = scene_record(sims, planners, seed, old)
        if record != old:
            write_json_atomic(path, record)
        records.append(record)
    kinds = [*planners, PRIOR]
    summary = summarize(records, kinds)
    comparisons = compare_models(records, list(planners))
    skipped = sum(r["status"] == "skipped" for r in records)
    payload = {
        "set": args.set,
        "scenes": args.scenes,
        "skipped": skipped,
        "models": {k: str(f) for k, f in folders.items()},
        "trials": trials,
        "reference": REFERENCE,
        "summary": summary,
        "comparisons": comparisons,
    }
    lines = [f"# Sim-to-sim transfer: {args.set}, {args.scenes} scene seeds", ""]
    calibrated = {k: pl.calibration is not None for k, pl in planners.items()}
    lines += format_table(summary, comparisons, skipped, trials, calibrated)
    save_results(args.name, payload, lines)


if __name__ == "__main__":
    main()
