"""What the MAP's stopping rule changes: the default's stopped ascent against all 100 steps.

On ``--scenes`` unseen test scenes (scene_seed(1000, j)) the shipped model (or ``--model``)
plans the MAP twice from the same prior draws: with the default ``PlanConfig()`` (at most 100
steps, ended once 20 gain no more than 1e-4) and with every one of the 100 steps
(``stop_tolerance=None``). The stopped run is the full run cut short, so the two grasps differ
only by the steps the rule skips; reported are how many grasps are the same to 1e-6, how far
apart the others are (mm, degrees), the log r each gets, and the outcome of each grasp in the
simulator (one trial, the first try: a grasp the same in both runs has the same outcome, and is
simulated once), with 95% Wilson intervals and the paired difference of the two success rates.
CPU seconds of each plan beside them (1 torch thread; 2 cores shared with other work).

Every scene's record is appended to ``--out`` (``runs/map_stopping/records.jsonl``) and a rerun
resumes from it. Writes ``benchmarks/results/map_stopping.{json,md}``.

    python benchmarks/map_stopping.py --scenes 250
"""

# ruff: noqa: E402
import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from simulators.grasping import GraspPlanner, GraspSimulator
from simulators.grasping.data.shards import scene_seed
from simulators.grasping.planning import PlanConfig
from simulators.grasping.results import paired_difference, wilson_interval

RESULTS = Path(__file__).parent / "results"
RUNS = {"stopped": PlanConfig(), "all steps": PlanConfig(stop_tolerance=None)}


def _apart(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Position (mm) and rotation angle (degrees) between grasps a and b (7,)."""
    dot = min(1.0, abs(float(np.dot(a[3:], b[3:]))))
    return 1000 * float(np.linalg.norm(a[:3] - b[:3])), float(np.degrees(2 * np.arccos(dot)))


def _scene_record(sim: GraspSimulator, planners: dict, j: int) -> dict:
    seed = scene_seed(1000, j)
    try:
        scene = sim.sample_scene(seed)
    except ValueError as err:  # no object in V
        return {"j": j, "seed": seed, "status": f"skipped: {err}"}
    record = {"j": j, "seed": seed, "status": "ok"}
    grasps = {}
    for name, planner in planners.items():
        cpu = time.process_time()
        try:
            planned = planner.plan(scene, "map")
        except ValueError as err:  # no feasible grasp
            return {"j": j, "seed": seed, "status": f"skipped: {err}"}
        record[name] = {"h": planned.h.tolist(), "log_r": planned.log_r,
                        "cpu_seconds": time.process_time() - cpu}  # fmt: skip
        grasps[name] = planned.h
    a, b = grasps.values()
    same = bool(np.allclose(a, b, atol=1e-6, rtol=0))
    outcomes = [sim.simulate(a, scene)]
    outcomes.append(outcomes[0] if same else sim.simulate(b, scene))
    for name, outcome in zip(planners, outcomes, strict=True):
        record[name]["success"] = bool(outcome.success)
        record[name]["reason"] = outcome.reason
    record["same"] = same
    record["apart_mm"], record["apart_deg"] = _apart(a, b)
    return record


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--model", default=None, help="model folder (default: the shipped one)")
    p.add_argument("--scenes", type=int, default=250)
    p.add_argument("--out", default="runs/map_stopping")
    args = p.parse_args()
    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "records.jsonl"
    records = {}
    if path.is_file():
        for line in path.read_text().splitlines():
            record = json.loads(line)
            records[record["j"]] = record
    planners = {
        name: GraspPlanner.pretrained(plan) if args.model is None
        else GraspPlanner.load(args.model, plan)
        for name, plan in RUNS.items()
    }  # fmt: skip
    with GraspSimulator("test") as sim, path.open("a") as sink:
        for j in tqdm(range(args.scenes), desc="scenes", initial=0):
            if j in records:
                continue
            records[j] = _scene_record(sim, planners, j)
            sink.write(json.dumps(records[j]) + "\n")
            sink.flush()
    ok = [records[j] for j in range(args.scenes) if records[j]["status"] == "ok"]
    summary = _summary(ok, args.scenes)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "map_stopping.json").write_text(json.dumps(summary, indent=2))
    lines = _table(summary, args.model or "the shipped model")
    (RESULTS / "map_stopping.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def _summary(ok: list[dict], scenes: int) -> dict:
    apart = [r for r in ok if not r["same"]]
    runs = {}
    for name in RUNS:
        wins = sum(r[name]["success"] for r in ok)
        runs[name] = {
            "successes": wins,
            "rate": wins / len(ok),
            "ci": wilson_interval(wins, len(ok)),
            "cpu_seconds_median": float(np.median([r[name]["cpu_seconds"] for r in ok])),
            "log_r_mean": float(np.mean([r[name]["log_r"] for r in ok])),
        }
    pairs = [{name: {"final": r[name]["success"]} for name in RUNS} for r in ok]
    return {
        "scenes": scenes,
        "evaluated": len(ok),
        "same": len(ok) - len(apart),
        "apart_mm_median": float(np.median([r["apart_mm"] for r in apart])) if apart else 0.0,
        "apart_mm_max": max((r["apart_mm"] for r in apart), default=0.0),
        "apart_deg_median": float(np.median([r["apart_deg"] for r in apart])) if apart else 0.0,
        "apart_deg_max": max((r["apart_deg"] for r in apart), default=0.0),
        "runs": runs,
        "paired": paired_difference(pairs, *RUNS),
    }


def _table(s: dict, model: str) -> list[str]:
    d = s["paired"]
    lines = [
        "# The MAP's stopping rule against all 100 steps (benchmarks/map_stopping.py)",
        "",
        f"{model}; {s['evaluated']} of {s['scenes']} unseen test scenes (the others have no "
        "object in V or no feasible grasp), floating hand, the same prior draws for both runs; "
        "one trial per grasp (the first try). CPU, 1 torch thread, 2 shared cores.",
        "",
        f"- the same grasp (to 1e-6) on {s['same']} of {s['evaluated']} scenes; on the others "
        f"{s['apart_mm_median']:.2g} mm and {s['apart_deg_median']:.2g} degrees apart "
        f"(median; at most {s['apart_mm_max']:.2g} mm, {s['apart_deg_max']:.2g} degrees)",
        f"- paired, stopped minus all steps: {d['wins']} scenes where only the stopped grasp "
        f"succeeds, {d['losses']} where only the other does: {d['difference']:+.1%} "
        f"({d['ci'][0]:+.1%} to {d['ci'][1]:+.1%}), McNemar p = {d['p_value']:.2f}",
        "",
        "| run | MAP success (first try) | 95% CI | mean log r | CPU s median |",
        "|---|---|---|---|---|",
    ]
    for name, r in s["runs"].items():
        lines.append(f"| {name} | {r['rate']:.1%} ({r['successes']}/{s['evaluated']}) | "
                     f"{r['ci'][0]:.1%}-{r['ci'][1]:.1%} | {r['log_r_mean']:.3f} | "
                     f"{r['cpu_seconds_median']:.2f} |")  # fmt: skip
    return lines


if __name__ == "__main__":
    main()
