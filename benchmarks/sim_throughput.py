"""Grasp simulator throughput: trials per second per core, cost per scene, and a naive baseline.

For ``--scenes`` training scenes (seeds 0, 1, ...), each with ``--grasps`` grasps drawn from the
prior p(h | V), measures:

- ms per scene for ``sample_scene``: latent sampling + world + 6 depth images (640 x 480) +
  dex noise + TSDF (N = 40) + bounding box and pose; and, separately, the fine TSDF
  (N = 120, fused on first access of ``scene.tsdf_fine``);
- trials per second per core of ``simulate_many`` over the prior samples (CPU time of this
  process; pybullet steps on one thread), with the mix of outcomes and the mean cost of each
  kind of outcome, and the base success rate of prior samples;
- the same trials by a naive loop that builds everything for every trial (new pybullet client,
  table, object, hand), in the same run, and whether its outcomes agree.

Targets: >= 20 trials/s/core averaged over prior samples, >= 3x the naive loop, <= 0.3 s per
scene. Writes benchmarks/results/sim_throughput.json and .md.

Run: .venv/bin/python benchmarks/sim_throughput.py [--scenes 20] [--grasps 50]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pybullet as pb
import torch

from simulators.grasping import REASONS, GraspSimulator, check_grasps
from simulators.grasping.hand.trial import GraspTrial
from simulators.grasping.world.scene import World

RESULTS = Path(__file__).parent / "results"


def _clock() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


def _since(start: tuple[float, float]) -> tuple[float, float]:
    wall, cpu = _clock()
    return wall - start[0], cpu - start[1]


def naive_trial(sim: GraspSimulator, scene, h: np.ndarray):
    """One trial the slow way: a fresh client with table, object and hand, then disconnect."""
    h = check_grasps(h)[0]  # the same normalised quaternion simulate() uses
    client = pb.connect(pb.DIRECT)
    try:
        # Same body order as the simulator (hand first), so that the physics is the same.
        trial = GraspTrial(client, config=sim.config.trial, geometry=sim.config.hand)
        world = World(client, scene.latent, sim.objects, sim.config.scene)
        trial.set_world(world.table_id, world.object_id)
        return trial.run(h[:3], h[3:], scene.latent.tau)
    finally:
        pb.disconnect(physicsClientId=client)


def main() -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=20)
    parser.add_argument("--grasps", type=int, default=50)
    parser.add_argument("--object-set", default="train")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)

    sim = GraspSimulator(args.object_set)
    scenes, grasps = [], []
    scene_wall, scene_cpu, fine_wall, fine_cpu = [], [], [], []
    for seed in range(args.scenes):
        start = _clock()
        scene = sim.sample_scene(seed)
        wall, cpu = _since(start)
        scene_wall.append(wall)
        scene_cpu.append(cpu)
        start = _clock()
        _ = scene.tsdf_fine
        wall, cpu = _since(start)
        fine_wall.append(wall)
        fine_cpu.append(cpu)
        scene.depths = None  # the fine grid is cached; the images are not needed any more
        scenes.append(scene)
        grasps.append(sim.prior(scene).sample((args.grasps,)).double().numpy())

    # The fast path: one world per scene, reset between trials.
    outcomes, trial_cpu = [], 0.0
    start = _clock()
    for scene, hs in zip(scenes, grasps, strict=True):
        outcomes.append(sim.simulate_many(hs, scene))
    fast_wall, fast_cpu = _since(start)
    flat = [o for outs in outcomes for o in outs]
    n = len(flat)

    # Cost of each kind of outcome (the same trials once more, one at a time).
    per_reason: dict[str, list[float]] = {r: [] for r in REASONS}
    for scene, hs in zip(scenes, grasps, strict=True):
        sim.world(scene.latent)
        for h in hs:
            t0 = time.process_time()
            out = sim.simulate(h, scene)
            per_reason[out.reason].append(time.process_time() - t0)
    trial_cpu = sum(sum(v) for v in per_reason.values())

    # The naive loop over the same trials.
    start = _clock()
    naive = [
        naive_trial(sim, scene, h) for scene, hs in zip(scenes, grasps, strict=True) for h in hs
    ]
    naive_wall, naive_cpu = _since(start)
    agree = float(np.mean([a.reason == b.reason for a, b in zip(flat, naive, strict=True)]))
    sim.close()

    counts = Counter(o.reason for o in flat)
    result = {
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "pybullet": pb.getAPIVersion(),
        },
        "scenes": args.scenes,
        "grasps_per_scene": args.grasps,
        "trials": n,
        "object_set": args.object_set,
        "scene_ms": {
            "wall_median": 1e3 * float(np.median(scene_wall)),
            "cpu_median": 1e3 * float(np.median(scene_cpu)),
            "wall_mean": 1e3 * float(np.mean(scene_wall)),
            "cpu_mean": 1e3 * float(np.mean(scene_cpu)),
        },
        "fine_tsdf_ms": {
            "wall_median": 1e3 * float(np.median(fine_wall)),
            "cpu_median": 1e3 * float(np.median(fine_cpu)),
        },
        "trials_per_s_per_core": n / fast_cpu,
        "trials_per_s_wall": n / fast_wall,
        "trials_per_s_per_core_second_pass": n / trial_cpu,
        "naive_trials_per_s_per_core": n / naive_cpu,
        "naive_trials_per_s_wall": n / naive_wall,
        "speedup_vs_naive_cpu": naive_cpu / fast_cpu,
        "speedup_vs_naive_wall": naive_wall / fast_wall,
        "naive_outcomes_agree": agree,
        "outcomes": {r: counts.get(r, 0) for r in REASONS},
        "outcome_fraction": {r: counts.get(r, 0) / n for r in REASONS},
        "ms_per_trial_by_outcome": {
            r: (1e3 * float(np.mean(v)) if v else None) for r, v in per_reason.items()
        },
        "mean_steps_by_outcome": {
            r: (float(np.mean([o.steps for o in flat if o.reason == r])) if counts.get(r) else None)
            for r in REASONS
        },
        "base_success_rate": counts.get("success", 0) / n,
        "targets": {"trials_per_s_per_core": 20, "speedup_vs_naive": 3, "scene_s": 0.3},
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "sim_throughput.json").write_text(json.dumps(result, indent=2) + "\n")
    (args.out / "sim_throughput.md").write_text(_markdown(result))
    print(_markdown(result))
    return result


def _markdown(r: dict) -> str:
    s, f = r["scene_ms"], r["fine_tsdf_ms"]
    lines = [
        "# Grasp simulator throughput (benchmarks/sim_throughput.py)",
        "",
        f"{r['scenes']} scenes of the '{r['object_set']}' set x {r['grasps_per_scene']} prior "
        f"samples = {r['trials']} trials; {r['machine']['cpus']} CPUs (shared). CPU time = "
        "this process's CPU time, the cost per core.",
        "",
        "| measure | value | target |",
        "|---|---|---|",
        f"| trials / s / core (simulate_many, CPU) | {r['trials_per_s_per_core']:.1f} | >= 20 |",
        f"| trials / s (wall) | {r['trials_per_s_wall']:.1f} | |",
        f"| naive loop, trials / s / core (CPU) | {r['naive_trials_per_s_per_core']:.1f} | |",
        f"| speed-up over the naive loop (CPU) | {r['speedup_vs_naive_cpu']:.1f}x | >= 3x |",
        f"| speed-up over the naive loop (wall) | {r['speedup_vs_naive_wall']:.1f}x | |",
        f"| naive and fast outcomes agree | {100 * r['naive_outcomes_agree']:.1f}% | |",
        f"| scene: sampling + depth + TSDF 40 (median, CPU) | {s['cpu_median']:.0f} ms | "
        "<= 300 ms |",
        f"| scene: the same, wall clock (median) | {s['wall_median']:.0f} ms | |",
        f"| fine TSDF 120^3 on first access (median, CPU / wall) | {f['cpu_median']:.0f} / "
        f"{f['wall_median']:.0f} ms | |",
        f"| base success rate of prior samples | {100 * r['base_success_rate']:.1f}% | |",
        "",
        "| outcome | trials | fraction | ms per trial (CPU) | mean physics steps |",
        "|---|---|---|---|---|",
    ]
    for reason in REASONS:
        ms = r["ms_per_trial_by_outcome"][reason]
        steps = r["mean_steps_by_outcome"][reason]
        lines.append(
            f"| {reason} | {r['outcomes'][reason]} | "
            f"{100 * r['outcome_fraction'][reason]:.1f}% | "
            f"{'-' if ms is None else f'{ms:.2f}'} | "
            f"{'-' if steps is None else f'{steps:.0f}'} |"
        )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
