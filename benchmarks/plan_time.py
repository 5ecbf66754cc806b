"""Planning time per grasp on one core: wall and CPU seconds of ``GraspPlanner.plan``.

For the shipped model (or ``--model``) on ``--scenes`` unseen test scenes: every method, the
MAP and MLE with the paper's 300 Riemannian steps, with 100, and with the default's stopped
steps (at most 100, ended once 20 steps gained <= 1e-4), and the MAP planning with the
UR5's reach (``plan(..., feasible=)`` with the arm cell's IK and path check, as
``sbi-grasp evaluate --arm ur5 --reach-aware``; its checks are part of the time). CPU time
(``time.process_time``) is reported beside wall time because the 2 cores here are shared with
other work, which stretches wall time but not the process's own CPU time. Target: at most 1 s
per grasp. Writes ``benchmarks/results/<name>.{json,md}`` (default ``plan_time``).

    python benchmarks/plan_time.py --scenes 10
"""

# ruff: noqa: E402
import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse
import dataclasses
import json
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch

from sbi_manifold.inference import EnsembleRatioEstimator
from simulators.grasping import GraspPlanner, GraspSimulator
from simulators.grasping.data.shards import scene_seed
from simulators.grasping.planning import PlanConfig

RESULTS = Path(__file__).parent / "results"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--model", default=None)
    p.add_argument("--scenes", type=int, default=10)
    p.add_argument("--name", default="plan_time", help="results file name")
    args = p.parse_args()
    torch.set_num_threads(1)
    default = PlanConfig()
    every = dict(stop_tolerance=None)  # all the steps
    cases = [
        ("map (300 steps)", "map", dict(num_iter=300, **every), False),
        ("map (100 steps)", "map", every, False),
        ("map (default: <= 100 steps, stopped)", "map", {}, False),
        ("mle (300 steps)", "mle", dict(num_iter=300, **every), False),
        ("mle (100 steps)", "mle", every, False),
        ("mle (default)", "mle", {}, False),
        ("best_of_prior", "best_of_prior", {}, False),
        ("prior", "prior", {}, False),
        ("map, with the UR5's reach (100 steps)", "map", every, True),
        ("map, with the UR5's reach (default)", "map", {}, True),
    ]
    times: dict[str, dict[str, list[float]]] = {}
    load_before = os.getloadavg()[0]
    sim = GraspSimulator("test", arm="ur5")
    scenes = []
    for j in range(args.scenes * 2):
        try:
            scenes.append(sim.sample_scene(scene_seed(1000, j)))
        except ValueError:
            continue
        if len(scenes) == args.scenes:
            break
    for key, method, changes, reach in cases:
        plan = dataclasses.replace(default, **changes)
        planner = (GraspPlanner.pretrained(plan) if args.model is None
                   else GraspPlanner.load(args.model, plan))  # fmt: skip
        histories = _record_ascents(planner)
        times[key] = {"wall": [], "cpu": [], "steps": [], "objective": [], "scene": []}
        for index, scene in enumerate(scenes):
            feasible = None
            if reach:
                sim.cell.set_scene(scene.latent, scene.fine_volume)  # the scene's robot cell
                feasible = lambda h: sim.cell.feasibility(h) == "ok"  # noqa: E731
            histories.clear()
            wall, cpu = time.perf_counter(), time.process_time()
            try:
                planner.plan(scene, method, feasible=feasible)
            except ValueError:
                continue
            times[key]["wall"].append(time.perf_counter() - wall)
            times[key]["cpu"].append(time.process_time() - cpu)
            if histories:
                times[key]["steps"].append(len(histories[0]) - 1)
                times[key]["objective"].append(float(histories[0][-1]))
                times[key]["scene"].append(index)
        print(key, {k: round(float(np.median(v)), 3) for k, v in times[key].items()
                    if v and k != "scene"}, flush=True)  # fmt: skip
    sim.close()
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{args.name}.json").write_text(json.dumps(times, indent=2))
    size = len(planner.estimator) if isinstance(planner.estimator, EnsembleRatioEstimator) else 1
    model = "Shipped model" if args.model is None else f"Model `{args.model}`"
    members = f"{size} member" + ("s" if size != 1 else "")
    lines = [
        "# Planning time per grasp (benchmarks/plan_time.py)",
        "",
        f"{model} ({members}), {len(scenes)} test scenes, 1000 prior draws, 1 torch thread; "
        f"load average (1 min) {load_before:.1f} before and {os.getloadavg()[0]:.1f} after, on "
        f"{os.cpu_count()} cores (other work stretches wall time, and CPU time less). Target: "
        "<= 1 s.",
        "",
        "Steps: mean Riemannian steps of the ascent; objective forgone: the largest amount by "
        "which a case's final objective falls below that of the same method with all 100 steps "
        "on the same scene (the default stops the steps once 20 of them gained <= 1e-4).",
        "",
        "| method | CPU s median | CPU s p90 | wall s median | wall s p90 | steps | "
        "objective forgone |",
        "|---|---|---|---|---|---|---|",
    ]
    for key, t in times.items():
        c, w = np.array(t["cpu"]), np.array(t["wall"])
        steps = f"{np.mean(t['steps']):.0f}" if t["steps"] else "-"
        lines.append(f"| {key} | {np.median(c):.2f} | {np.percentile(c, 90):.2f} | "
                     f"{np.median(w):.2f} | {np.percentile(w, 90):.2f} | {steps} | "
                     f"{forgone(times, key)} |")  # fmt: skip
    lines += ["", "Run: `python benchmarks/plan_time.py " + shlex.join(sys.argv[1:]) + "`"]
    (RESULTS / f"{args.name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def _record_ascents(planner: GraspPlanner) -> list:
    """A list that receives the objective's history of each ascent ``planner`` runs."""
    histories: list = []
    ascend = planner._ascend

    def recorded(*args, **kwargs):
        result = ascend(*args, **kwargs)
        histories.append(result.history.detach().reshape(-1).numpy())
        return result

    planner._ascend = recorded
    return histories


def forgone(times: dict, key: str) -> str:
    """Largest drop of ``key``'s final objective below the all-100-steps case of its method,
    on the scenes both planned (``times[case]["scene"]`` names the scene of each objective)."""
    base = {
        "map (default: <= 100 steps, stopped)": "map (100 steps)",
        "mle (default)": "mle (100 steps)",
        "map, with the UR5's reach (default)": "map, with the UR5's reach (100 steps)",
    }
    if key not in base:
        return "-"
    full = dict(zip(times[base[key]]["scene"], times[base[key]]["objective"], strict=True))
    mine = dict(zip(times[key]["scene"], times[key]["objective"], strict=True))
    gap = [full[j] - mine[j] for j in mine if j in full]
    return f"{max(gap):.1e}" if gap else "-"


if __name__ == "__main__":
    main()
