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
  the hand during the 1 s hold (``Hold.slip``), i.e. mm/s over that second;
- the stress survival of the successes: the share still held by the trial's success rule after
  2 s more and 1 g sideways in four directions (``GraspTrial.stress``, run after the timing);
- for the hands of ``--reference`` (default: the parallel jaw; the Robotiq's is measured by
  ``trial_convergence.py``): the agreement of the labels with those of a refined trial of the
  same draws (time step 1/960 s, 150 solver iterations), and that trial's cost.

Writes benchmarks/results/hand_trial_cost.json and .md.

Run: .venv/bin/python benchmarks/hand_trial_cost.py [--scenes 4] [--grasps 25]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from yardstick import yardstick_seconds

from simulators.grasping import REASONS, GraspSimulator, check_grasps
from simulators.grasping.hand.hands import as_hand, get_hand
from simulators.grasping.hand.version import trial_version
from simulators.grasping.prior.feasible import NoFeasibleGraspError
from simulators.grasping.simulator import SimulatorConfig

RESULTS = Path(__file__).parent / "results"


#: The refined trial labels are compared with (``--reference``).
REFINED = {"time_step": 1.0 / 960.0, "solver_iterations": 150}


def measure_hand(hand: str, scenes: int, grasps: int, refined: bool = False) -> dict:
    """Trials of ``grasps`` prior draws on each of ``scenes`` test scenes with ``hand`` (with
    ``refined``: under the refined trial ``REFINED``)."""
    times, reasons, steps, slips, survived = [], [], [], [], []
    skipped = 0
    default = as_hand(hand).default_trial()
    trial = replace(default, **REFINED) if refined else default
    with GraspSimulator("test", SimulatorConfig(trial=trial, hand=hand)) as sim:
        for seed in range(scenes):
            scene = sim.sample_scene(seed)
            try:
                hs = check_grasps(sim.prior_grasps(scene, grasps, seed))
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
                    sim.trial.run(h[:3], h[3:], scene.latent.tau, park=False)
                    survived.append(sim.trial.stress())
                    sim.trial.park()
    times, steps = np.asarray(times), np.asarray(steps)
    stepped = steps > 0
    counts = Counter(reasons)
    hold = get_hand(hand)
    return {
        "hand": hand,
        "trial_version": trial_version(trial, hold),
        "labels": [r == "success" for r in reasons],
        "trials": int(len(times)),
        "scenes_without_feasible_grasps": skipped,
        "ms_per_trial": 1e3 * float(times.mean()),
        "ms_per_stepped_trial": 1e3 * float(times[stepped].mean()) if stepped.any() else None,
        "stepped_share": float(stepped.mean()),
        "reasons": {r: counts.get(r, 0) for r in REASONS if counts.get(r, 0)},
        "success_rate": counts.get("success", 0) / max(len(reasons), 1),
        "creep_median_mm_per_s": 1e3 * float(np.median(slips)) if slips else None,
        "creep_p90_mm_per_s": 1e3 * float(np.quantile(slips, 0.9)) if slips else None,
        "stress_survival": float(np.mean(survived)) if survived else None,
    }


def markdown(result: dict) -> str:
    """The table of ``result`` (module docstring)."""
    rows = [
        "| hand | trials | CPU ms / trial | CPU ms / stepped trial | x yardstick | successes "
        "| outcomes | creep of successes, median (p90), mm/s | stress survival |",
        "|---|---|---|---|---|---|---|---|---|",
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
            f"{r['ms_per_trial'] / 1e3 / yard:.3f} | {r['success_rate']:.1%} | {mix} | {creep} | "
            f"{'-' if r['stress_survival'] is None else format(r['stress_survival'], '.1%')} |"
        )
    ratio = result["hands"][-1]["ms_per_trial"] / result["hands"][0]["ms_per_trial"]
    refs = [
        f"- {r['hand']}: {r['reference']['agreement']:.1%} of the labels agree with the refined "
        f"trial's (1/960 s, 150 iterations: {r['reference']['ms_per_trial']:.0f} ms per trial, "
        f"{r['reference']['success_rate']:.1%} successes, creep "
        f"{r['reference']['creep_median_mm_per_s']:.3f} mm/s)"
        for r in result["hands"]
        if "reference" in r
    ]
    return (
        "# Trial cost per hand\n\n"
        f"Prior draws of each hand's own p(h | V) on {result['scenes']} test scenes, "
        f"{result['grasps']} per scene, the hand's default trial; CPU time of one process "
        f"({result['machine']}). Yardstick: {yard:.3f} s CPU (median of the runs before and "
        "after). The creep is the object's displacement in the hand over the 1 s hold.\n\n"
        + "\n".join(rows)
        + f"\n\n{result['hands'][-1]['hand']} / {result['hands'][0]['hand']}: "
        f"{ratio:.2f} x the CPU time per trial.\n\n"
        + (
            "Against a refined trial of the same draws:\n\n" + "\n".join(refs) + "\n\n"
            if refs
            else ""
        )
        + f"Run: `{result['command']}`\n"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--hands", nargs="+", default=["robotiq_3f", "parallel_jaw"])
    parser.add_argument("--scenes", type=int, default=4)
    parser.add_argument("--grasps", type=int, default=25)
    parser.add_argument("--reference", nargs="*", default=["parallel_jaw"])
    args = parser.parse_args()
    torch.set_num_threads(1)
    before = yardstick_seconds()
    hands = [measure_hand(h, args.scenes, args.grasps) for h in args.hands]
    for entry in hands:
        if entry["hand"] in args.reference:
            ref = measure_hand(entry["hand"], args.scenes, args.grasps, refined=True)
            same = np.equal(entry["labels"], ref["labels"])
            entry["reference"] = {
                **REFINED,
                "trial_version": ref["trial_version"],
                "agreement": float(same.mean()),
                "success_rate": ref["success_rate"],
                "ms_per_trial": ref["ms_per_trial"],
                "creep_median_mm_per_s": ref["creep_median_mm_per_s"],
            }
    after = yardstick_seconds()
    result = {
        "scenes": args.scenes,
        "grasps": args.grasps,
        "yardstick_seconds": float(np.median([before, after])),
        "yardstick_before_after": [before, after],
        "hands": hands,
        "machine": f"{platform.machine()}, {platform.python_version()}",
        "command": "python benchmarks/hand_trial_cost.py "
        f"--scenes {args.scenes} --grasps {args.grasps} --hands {' '.join(args.hands)} "
        f"--reference {' '.join(args.reference)}",
    }
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "hand_trial_cost.json").write_text(json.dumps(result, indent=2) + "\n")
    text = markdown(result)
    (RESULTS / "hand_trial_cost.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
