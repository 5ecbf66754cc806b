"""Planning time per grasp on one core: wall and CPU seconds of ``GraspPlanner.plan``.

For the shipped model (or ``--model``) on ``--scenes`` unseen test scenes: every method, the
MAP and MLE with the paper's 300 Riemannian steps and with 100, and the MAP planning with the
UR5's reach (``plan(..., feasible=)`` with the arm cell's IK and path check, as
``sbi-grasp evaluate --arm ur5 --reach-aware``; its checks are part of the time). CPU time
(``time.process_time``) is reported beside wall time because the 2 cores here are shared with
other work, which stretches wall time but not the process's own CPU time. Target: at most 1 s
per grasp. Writes ``benchmarks/results/plan_time.{json,md}``.

    python benchmarks/plan_time.py --scenes 10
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

from simulators.grasping import GraspPlanner, GraspSimulator
from simulators.grasping.data.shards import scene_seed
from simulators.grasping.planning import PlanConfig

RESULTS = Path(__file__).parent / "results"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--model", default=None)
    p.add_argument("--scenes", type=int, default=10)
    args = p.parse_args()
    torch.set_num_threads(1)
    cases = [("map", 300), ("map", 100), ("mle", 300), ("mle", 100), ("best_of_prior", 0),
             ("prior", 0), ("map, with the UR5's reach", 100)]  # fmt: skip
    times: dict[str, dict[str, list[float]]] = {}
    sim = GraspSimulator("test", arm="ur5")
    scenes = []
    for j in range(args.scenes * 2):
        try:
            scenes.append(sim.sample_scene(scene_seed(1000, j)))
        except ValueError:
            continue
        if len(scenes) == args.scenes:
            break
    for method, iters in cases:
        plan = PlanConfig(num_iter=max(iters, 1))
        planner = (GraspPlanner.pretrained(plan) if args.model is None
                   else GraspPlanner.load(args.model, plan))  # fmt: skip
        key = f"{method}" + (f" ({iters} steps)" if iters else "")
        times[key] = {"wall": [], "cpu": []}
        reach = method.endswith("reach")
        for scene in scenes:
            feasible = None
            if reach:
                sim.cell.set_scene(scene.latent, scene.fine_volume)  # the scene's robot cell
                feasible = lambda h: sim.cell.feasibility(h) == "ok"  # noqa: E731
            wall, cpu = time.perf_counter(), time.process_time()
            try:
                planner.plan(scene, "map" if reach else method, feasible=feasible)
            except ValueError:
                continue
            times[key]["wall"].append(time.perf_counter() - wall)
            times[key]["cpu"].append(time.process_time() - cpu)
        print(key, {k: round(float(np.median(v)), 3) for k, v in times[key].items()}, flush=True)
    sim.close()
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "plan_time.json").write_text(json.dumps(times, indent=2))
    lines = [
        "# Planning time per grasp (benchmarks/plan_time.py)",
        "",
        f"Shipped model (4 members), {len(scenes)} test scenes, 1000 prior draws, 1 torch thread; "
        "2 cores shared with other work (wall time stretched by it, CPU time not). Target: <= 1 s.",
        "",
        "| method | CPU s median | CPU s p90 | wall s median | wall s p90 |",
        "|---|---|---|---|---|",
    ]
    for key, t in times.items():
        c, w = np.array(t["cpu"]), np.array(t["wall"])
        lines.append(f"| {key} | {np.median(c):.2f} | {np.percentile(c, 90):.2f} | "
                     f"{np.median(w):.2f} | {np.percentile(w, 90):.2f} |")  # fmt: skip
    (RESULTS / "plan_time.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
