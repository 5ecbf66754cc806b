"""The cost of a grasp trial with each hand, measured in one process, and what it labels.

For every registered hand of ``--hands`` (default: the Robotiq 3F and the parallel jaw), on the
same ``--scenes`` scenes of the test object set (seeds 0, 1, ...), draws ``--grasps`` grasps of
that hand's own prior p(h | V) per scene (the same torch seed per scene) and runs their trials
with the hand's default trial. Reports, per hand:

- CPU milliseconds per trial (this process's CPU time: the machine is shared, so wall clock
  overstates it), over all draws and over the trials that step the physics (those that close
  the hand), and that cost as a ratio to the yardstick (``yardstick.py``: 2,000 steps of 12
  boxes settling on a plane), measured in the same run before and after the trials;
- the outcome mix and the success rate on prior draws;
- the creep of the successes: the median (and 90th percentile) of the object's displacement in
  the hand during the 1 s hold (``Hold.slip``), i.e. mm/s over that second.

Writes benchmarks/results/hand_trial_cost.json and .md.

Run: .venv/bin/python benchmarks/hand_trial_cost.py [--scenes 4] [--grasps 25]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections import Counter
from pathlib import Path

import numpy as np
import torch
from yardstick import yardstick_seconds

from simulators.grasping import REASONS, GraspSimulator, check_grasps
from simulators.grasping.hand.hands import get_hand
from simulators.grasping.hand.version import trial_version
from simulators.grasping.prior.feasible import NoFeasibleGraspError

RESULTS = Path(__file__).parent / "results"


def measure_hand(hand: str, scenes: int, grasps: int) -> dict:
    """Trials of ``grasps`` prior draws on each of ``scenes`` test scenes with ``hand``."""
    times, reasons, steps, slips = [], [], [], []
    skipped = 0
    with GraspSimulator("test", hand=hand) as sim:
        for seed in range(scenes):
            scene = sim.sample_scene(seed)
            torch.manual_seed(seed)
            try:
                hs = check_grasps(sim.prior(scene).sample((grasps,)).double().numpy())
            except NoFeasibleGraspError:
                skipped += 1
                continue
            sim.simulate(hs[0], scene)  # builds the scene's world outside the timing
            for h in hs:
                t = time.process_time()
                outcome = sim.simulate(h, scene)
                times.append(time.process_time() - t)
                reasons.append(outcome.reason)
                steps.append(outcome.steps)
                if outcome.success:
                    slips.append(sim.trial.hold.slip)
    times, steps = np.asarray(times), np.asarray(steps)
    stepped = steps > 0
    counts = Counter(reasons)
    hold = get_hand(hand)
    return {
        "hand": hand,
        "trial_version": trial_version(hand=hold),
        "trials": int(len(times)),
        "scenes_without_feasible_grasps": skipped,
        "ms_per_trial": 1e3 * float(times.mean()),
        "ms_per_stepped_trial": 1e3 * float(times[stepped].mean()) if stepped.any() else None,
        "stepped_share": float(stepped.mean()),
        "reasons": {r: counts.get(r, 0) for r in REASONS if counts.get(r, 0)},
        "success_rate": counts.get("success", 0) / max(len(reasons), 1),
        "creep_median_mm_per_s": 1e3 * float(np.median(slips)) if slips else None,
        "creep_p90_mm_per_s": 1e3 * float(np.quantile(slips, 0.9)) if slips else None,
    }


def markdown(result: dict) -> str:
    """The table of ``result`` (module docstring)."""
    rows = [
        "| hand | trials | CPU ms / trial | CPU ms / stepped trial | x yardstick | successes "
        "| outcomes | creep of successes, median (p90), mm/s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    yard = result["yardstick_seconds"]
    for r in result["hands"]:
        mix = ", ".join(f"{k} {v}" for k, v in r["reasons"].items())
        creep = (
            "-" if r["creep_median_mm_per_s"] is None
            else f"{r['creep_median_mm_per_s']:.3f} ({r['creep_p90_mm_per_s']:.3f})"
        )  # fmt: skip
        stepped = r["ms_per_stepped_trial"]
        rows.append(
            f"| {r['hand']} (`{r['trial_version']}`) | {r['trials']} | {r['ms_per_trial']:.1f} | "
            f"{'-' if stepped is None else f'{stepped:.1f}'} | "
            f"{r['ms_per_trial'] / 1e3 / yard:.3f} | {r['success_rate']:.1%} | {mix} | {creep} |"
        )
    ratio = result["hands"][-1]["ms_per_trial"] / result["hands"][0]["ms_per_trial"]
    return (
        "# Trial cost per hand\n\n"
        f"Prior draws of each hand's own p(h | V) on {result['scenes']} test scenes, "
        f"{result['grasps']} per scene, the hand's default trial; CPU time of one process "
        f"({result['machine']}). Yardstick: {yard:.3f} s CPU (median of the runs before and "
        "after). The creep is the object's displacement in the hand over the 1 s hold.\n\n"
        + "\n".join(rows)
        + f"\n\n{result['hands'][-1]['hand']} / {result['hands'][0]['hand']}: "
        f"{ratio:.2f} x the CPU time per trial.\n\nRun: `{result['command']}`\n"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--hands", nargs="+", default=["robotiq_3f", "parallel_jaw"])
    parser.add_argument("--scenes", type=int, default=4)
    parser.add_argument("--grasps", type=int, default=25)
    args = parser.parse_args()
    torch.set_num_threads(1)
    before = yardstick_seconds()
    hands = [measure_hand(h, args.scenes, args.grasps) for h in args.hands]
    after = yardstick_seconds()
    result = {
        "scenes": args.scenes,
        "grasps": args.grasps,
        "yardstick_seconds": float(np.median([before, after])),
        "yardstick_before_after": [before, after],
        "hands": hands,
        "machine": f"{platform.machine()}, {platform.python_version()}",
        "command": "python benchmarks/hand_trial_cost.py "
        f"--scenes {args.scenes} --grasps {args.grasps} --hands {' '.join(args.hands)}",
    }
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "hand_trial_cost.json").write_text(json.dumps(result, indent=2) + "\n")
    text = markdown(result)
    (RESULTS / "hand_trial_cost.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
