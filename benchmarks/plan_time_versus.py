"""Planning time of this checkout against another commit's code, timed in alternation.

Times on a shared machine drift with the cores' speed, so a speed-up is measured by running
both codes one after the other, ``--rounds`` times, on the same scenes: the MAP of the shipped
model on ``--scenes`` test scenes, with and without the UR5's reach (``plan(...,
feasible=)``), CPU time of one process on one torch thread. The other code runs from a git
worktree of ``--commit`` (removed afterwards). The planned grasps of both are compared bit for
bit. Writes ``benchmarks/results/plan_time_versus.{json,md}``.

    python benchmarks/plan_time_versus.py --commit 22097bd --scenes 30 --rounds 2
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"

#: Run in either checkout: the CPU seconds and grasps of each case (JSON on stdout).
TIMING = """
import json, os, sys, time
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
import torch
torch.set_num_threads(1)
from simulators.grasping import GraspPlanner, GraspSimulator
from simulators.grasping.data.shards import scene_seed
sim = GraspSimulator("test", arm="ur5")
scenes, j = [], 0
while len(scenes) < int(sys.argv[1]):
    try:
        scenes.append(sim.sample_scene(scene_seed(1000, j)))
    except ValueError:
        pass
    j += 1
out = {}
for case, reach in (("map", False), ("map, with the UR5's reach", True)):
    planner, cpu, grasps = GraspPlanner.pretrained(), [], []
    for s in scenes:
        check = None
        if reach:
            sim.cell.set_scene(s.latent, s.fine_volume)
            check = lambda h: sim.cell.feasibility(h) == "ok"
        t = time.process_time()
        grasps.append(planner.plan(s, "map", feasible=check).h.tolist())
        cpu.append(time.process_time() - t)
    out[case] = {"cpu": cpu, "h": grasps}
print(json.dumps(out))
"""


def _time(checkout: Path, scenes: int) -> dict:
    env = {**os.environ, "PYTHONPATH": str(checkout)}
    run = subprocess.run([sys.executable, "-c", TIMING, str(scenes)], cwd=checkout, env=env,
                         capture_output=True, text=True, check=True)  # fmt: skip
    return json.loads(run.stdout.strip().splitlines()[-1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--commit", required=True, help="the code to compare against")
    p.add_argument("--scenes", type=int, default=30)
    p.add_argument("--rounds", type=int, default=2)
    args = p.parse_args()
    runs: dict[str, list[dict]] = {args.commit: [], "this checkout": []}
    with tempfile.TemporaryDirectory() as tmp:
        other = Path(tmp) / "other"
        subprocess.run(["git", "worktree", "add", "-q", "--detach", str(other), args.commit],
                       cwd=ROOT, check=True)  # fmt: skip
        try:
            for r in range(args.rounds):
                for name, checkout in ((args.commit, other), ("this checkout", ROOT)):
                    runs[name].append(_time(checkout, args.scenes))
                    medians = {k: round(float(np.median(v["cpu"])), 3)
                               for k, v in runs[name][-1].items()}  # fmt: skip
                    print(f"round {r + 1}, {name}: CPU s median {medians}", flush=True)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(other)], cwd=ROOT)
    cases = list(runs["this checkout"][0])
    same = {c: all(a[c]["h"] == b[c]["h"] for a in runs[args.commit] for b in runs["this checkout"])
            for c in cases}  # fmt: skip
    RESULTS.mkdir(exist_ok=True)
    payload = {"commit": args.commit, "scenes": args.scenes, "runs": runs, "same_grasps": same}
    (RESULTS / "plan_time_versus.json").write_text(json.dumps(payload))
    lines = [
        "# Planning time against another commit (benchmarks/plan_time_versus.py)",
        "",
        f"Shipped model, {args.scenes} test scenes, the MAP (default PlanConfig); CPU s median "
        f"(90th percentile) of one process on one torch thread, per round; the two codes run "
        f"in alternation, {args.rounds} rounds, on {os.cpu_count()} cores.",
        "",
        "| code | " + " | ".join(cases) + " |",
        "|---|" + "---|" * len(cases),
    ]
    for name, rounds in runs.items():
        cells = [", ".join(f"{np.median(r[c]['cpu']):.2f} ({np.percentile(r[c]['cpu'], 90):.2f})"
                           for r in rounds) for c in cases]  # fmt: skip
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", "Planned grasps the same to the last bit: "
              + ", ".join(f"{c}: {'yes' if ok else 'no'}" for c, ok in same.items()) + ".", "",
              f"Run: `python benchmarks/plan_time_versus.py --commit {args.commit} --scenes "
              f"{args.scenes} --rounds {args.rounds}`"]  # fmt: skip
    (RESULTS / "plan_time_versus.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
