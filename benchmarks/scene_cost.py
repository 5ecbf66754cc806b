"""Where the CPU of one generated scene goes, measured on a dataset's own committed scenes.

For the first ``--scenes`` scenes from index ``--first`` on that the label shards of ``--data``
hold (scene j has seed ``scene_seed(seed, j)``; skipped seeds are passed over), takes the steps
of the generator's ``executors.simulate_scene`` one by one (sample the scene, render its depth
images and fuse V; draw the M prior grasps with torch seeded by the scene seed; run their M
trials, under ``cProfile``) and reports per scene:

- the CPU seconds of each of the three phases (this process's CPU time);
- within the trials, the share of the CPU spent inside ``pybullet.stepSimulation`` (its own
  time in the profile), the number of physics steps per grasp and the CPU microseconds per step;
- whether the scene came out as committed: the digest of V, and the label (success and reason)
  of every grasp. The trial of the dataset must be the trial the simulator runs now.

The profile's own cost falls on the Python calls, not on the physics engine's, so the share of
``stepSimulation`` is, if anything, understated.

Writes benchmarks/results/scene_cost.json and .md (or ``--name``).

Run: .venv/bin/python benchmarks/scene_cost.py --data datasets/robotiq_3f-train [--scenes 3]
"""

from __future__ import annotations

import argparse
import cProfile
import json
import platform
import pstats
import time
from pathlib import Path

import numpy as np

from simulators.grasping import REASONS
from simulators.grasping.data import executors
from simulators.grasping.data.shards import read_config, read_shard, scene_seed, shard_path
from simulators.grasping.data.volumes import volume_digest
from simulators.grasping.hand.version import trial_version

RESULTS = Path(__file__).parent / "results"


def committed_scenes(root: Path, first: int, count: int) -> list[dict]:
    """The labels of the first ``count`` scenes from scene index ``first`` on that the shards
    of ``root`` hold, in seed order: dicts with ``seed``, ``digest``, ``grasps (M, 7)``,
    ``success (M,)`` and ``reason (M,)``.

    Raises:
        ValueError: fewer than ``count`` such scenes are committed in consecutive shards.
    """
    config = read_config(root)
    keys = ("seeds", "digests", "grasps", "success", "reason")
    found: list[dict] = []
    k, lowest = first // config.scenes_per_shard, scene_seed(config.seed, first)
    while len(found) < count and shard_path(root, k).is_file():
        labels = read_shard(shard_path(root, k), keys=keys)
        for i, seed in enumerate(labels["seeds"]):
            if int(seed) >= lowest and len(found) < count:
                found.append(
                    {
                        "seed": int(seed),
                        "digest": str(labels["digests"][i]),
                        "grasps": labels["grasps"][i],
                        "success": labels["success"][i],
                        "reason": labels["reason"][i],
                    }
                )
        k += 1
    if len(found) < count:
        raise ValueError(
            f"{str(root)!r} holds {len(found)} scenes from scene {first} on in consecutive "
            f"shards, fewer than the {count} asked for"
        )
    return found


def _step_time(profile: cProfile.Profile) -> tuple[float, int]:
    """The own time (s) and the calls of ``stepSimulation`` in ``profile``."""
    for (_, _, name), (_, calls, own, _, _) in pstats.Stats(profile).stats.items():
        if "stepSimulation" in name:
            return own, calls
    return 0.0, 0


def profile_scene(sim, committed: dict) -> dict:
    """The phases of one scene seed of the generator under cProfile, and whether it reproduced
    the committed labels ``committed`` (:func:`committed_scenes`)."""
    seed, m = committed["seed"], len(committed["success"])
    t0 = time.process_time()
    scene = sim.sample_scene(seed)
    t1 = time.process_time()
    hs = sim.prior_grasps(scene, m, seed)
    t2 = time.process_time()
    profile = cProfile.Profile(time.process_time)
    profile.enable()
    outcomes = sim.simulate_many(hs, scene)
    profile.disable()
    t3 = time.process_time()
    step_s, steps = _step_time(profile)
    success = np.array([o.success for o in outcomes])
    reason = np.array([REASONS.index(o.reason) for o in outcomes])
    return {
        "seed": seed,
        "object": scene.latent.object_name,
        "grasps": m,
        "scene_s": t1 - t0,
        "prior_s": t2 - t1,
        "trials_s": t3 - t2,
        "step_share_of_trials": step_s / (t3 - t2),
        "steps_per_grasp": steps / m,
        "us_per_step": 1e6 * step_s / max(steps, 1),
        "same_volume": volume_digest(np.asarray(scene.tsdf, dtype=np.float32))
        == committed["digest"],
        "same_grasps": bool(np.array_equal(hs.astype(np.float32), committed["grasps"])),
        "same_labels": int(
            np.sum((success == committed["success"]) & (reason == committed["reason"]))
        ),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, required=True, help="a grasp dataset folder")
    parser.add_argument("--first", type=int, default=0, help="the first scene index")
    parser.add_argument("--scenes", type=int, default=3)
    parser.add_argument("--name", default="scene_cost", help="the results' file stem")
    args = parser.parse_args()
    if args.scenes < 1 or args.first < 0:
        parser.error(f"--scenes must be >= 1 and --first >= 0, got {args.scenes}, {args.first}")

    config = read_config(args.data)
    sim = executors.simulator_for(config)
    running = trial_version(sim.config.trial, sim.config.hand)
    if running != config.trial_version:
        raise SystemExit(
            f"{args.data} was labelled by trial {config.trial_version}, the simulator runs "
            f"{running}: its scenes would not reproduce"
        )
    rows = [profile_scene(sim, c) for c in committed_scenes(args.data, args.first, args.scenes)]

    def mean(key: str) -> float:
        return float(np.mean([r[key] for r in rows]))

    total = mean("scene_s") + mean("prior_s") + mean("trials_s")
    out = {
        "data": str(args.data),
        "trial": config.trial_version,
        "machine": f"{platform.processor() or platform.machine()}, {platform.python_version()}",
        "rows": rows,
        "mean": {
            "scene_s": mean("scene_s"),
            "prior_s": mean("prior_s"),
            "trials_s": mean("trials_s"),
            "total_s": total,
            "step_share_of_trials": mean("step_share_of_trials"),
            "step_share_of_scene": mean("step_share_of_trials") * mean("trials_s") / total,
            "steps_per_grasp": mean("steps_per_grasp"),
            "us_per_step": mean("us_per_step"),
        },
    }
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{args.name}.json").write_text(json.dumps(out, indent=2) + "\n")

    lines = [
        f"# Where a generated scene's CPU goes: `{args.data}`",
        "",
        f"Trial {config.trial_version}; {len(rows)} committed scenes from scene {args.first} on, "
        "each run as the generator runs it, the trials under cProfile (CPU seconds of this "
        "process).",
        "",
        "| seed | object | scene and V (s) | prior draws (s) | trials (s) | in stepSimulation "
        "| steps per grasp | us per step | V as committed | labels as committed |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['seed']} | {r['object']} | {r['scene_s']:.2f} | {r['prior_s']:.2f} | "
            f"{r['trials_s']:.1f} | {r['step_share_of_trials']:.0%} | "
            f"{r['steps_per_grasp']:.0f} | {r['us_per_step']:.0f} | "
            f"{'yes' if r['same_volume'] else 'NO'} | {r['same_labels']} / {r['grasps']} |"
        )
    m = out["mean"]
    lines += [
        "",
        f"Mean: {m['total_s']:.1f} s of CPU a scene, {m['trials_s'] / m['total_s']:.0%} of it "
        f"in the trials and {m['step_share_of_scene']:.0%} inside `stepSimulation` "
        f"({m['steps_per_grasp']:.0f} steps a grasp at {m['us_per_step']:.0f} us). The "
        "profile's own cost falls on the Python calls, so that share is if anything "
        "understated. The first scene of a process also pays its one-time setup.",
        "",
        f"Run: `python benchmarks/scene_cost.py --data {args.data} --first {args.first} "
        f"--scenes {args.scenes}" + (f" --name {args.name}`" if args.name != "scene_cost" else "`"),
    ]
    (RESULTS / f"{args.name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
