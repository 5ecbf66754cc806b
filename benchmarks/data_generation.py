"""Throughput of ``sbi-grasp generate`` by executor, the outcome mix, and the storage per scene.

Runs the same small config (``--scenes`` x ``--grasps`` prior grasps of the ``train`` split) with

- ``in-process``: one process, no pool (``workers=1``);
- ``local``: the process pool over ``--workers`` processes (the default executor);
- ``ray``: Ray's task API on a local instance of ``--workers`` CPUs;

and reports wall time, trials / s (all cores) and trials / s / core, checks that all executors
wrote the same shard files byte for byte, and gives the outcome mix, the success rate, the
compressed bytes per scene, the cost of each stage (scene + depth + TSDF, prior draws, trials)
measured in one process on the first ``--stage-scenes`` scenes, and what 8,000 scenes x 64
grasps would take at the measured rate. Start-up (worker processes importing torch and PyBullet,
Ray's start) is inside the wall time, as a user sees it. Writes
``benchmarks/results/data_generation.json`` and ``.md``.

    python benchmarks/data_generation.py --scenes 24 --grasps 64 --workers 2

With ``--records DATASET`` it runs nothing and reports instead the rate a real dataset was
generated at, from the cost records its generator runs left (``data/costs.py``): scene seeds
per CPU-hour over every recorded shard, by machine, and the CPU-hours its missing scenes need.
Writes ``benchmarks/results/data_generation_records.{json,md}``.

    python benchmarks/data_generation.py --records datasets/robotiq_3f-train
"""

# ruff: noqa: E402
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from simulators.grasping import GraspSimulator
from simulators.grasping.data.costs import summarize_costs
from simulators.grasping.data.generate import generate_dataset, summarize_dataset
from simulators.grasping.data.shards import DatasetConfig, scene_seed, shard_path
from simulators.grasping.data.volumes import volume_path
from simulators.grasping.hand.version import trial_version

RESULTS = Path(__file__).parent / "results"
TARGET_SCENES, TARGET_GRASPS = 8000, 64


def run_executor(config: DatasetConfig, executor: str, workers: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "data"
        start = time.perf_counter()
        summary = generate_dataset(
            root, config, show_progress=False, executor=executor, workers=workers
        )
        wall = time.perf_counter() - start
        shards = [shard_path(root, k).read_bytes() for k in range(config.num_shards)]
        volumes = sum(volume_path(root, k).stat().st_size for k in range(config.num_shards))
    trials = summary["grasps"]
    return {
        "workers": workers,
        "wall_s": wall,
        "scenes": summary["scenes"],
        "trials": trials,
        "trials_per_s": trials / wall,
        "trials_per_s_per_core": trials / wall / workers,
        "summary": summary,
        "bytes": sum(len(b) for b in shards),
        "volume_bytes": volumes,
        "scenes_per_core_hour": summary["scenes"] / (wall * workers) * 3600,
        "_shards": shards,
    }


def stage_costs(config: DatasetConfig, scenes: int) -> dict:
    """Seconds per scene of each stage, one process (wall, and this process's CPU time)."""
    times = {"scene_depth_tsdf_s": [], "prior_draws_s": [], "trials_s": [], "trials_cpu_s": [],
             "scene_cpu_s": []}  # fmt: skip
    with GraspSimulator(config.object_set) as sim:
        for j in range(scenes):
            seed = scene_seed(config.seed, j)
            t0, c0 = time.perf_counter(), time.process_time()
            try:
                scene = sim.sample_scene(seed)
            except ValueError:
                continue
            t1 = time.perf_counter()
            hs = sim.prior_grasps(scene, config.grasps_per_scene, seed)
            t2, c2 = time.perf_counter(), time.process_time()
            sim.simulate_many(hs, scene)
            t3, c3 = time.perf_counter(), time.process_time()
            times["trials_cpu_s"].append(c3 - c2)
            times["scene_cpu_s"].append(c3 - c0)
            times["scene_depth_tsdf_s"].append(t1 - t0)
            times["prior_draws_s"].append(t2 - t1)
            times["trials_s"].append(t3 - t2)
    out = {k: float(np.mean(v)) for k, v in times.items()}
    out["per_trial_s"] = out["trials_s"] / config.grasps_per_scene
    out["per_trial_cpu_s"] = out["trials_cpu_s"] / config.grasps_per_scene
    out["scenes"] = len(times["trials_s"])
    out["scenes_per_cpu_hour"] = 3600 / out["scene_cpu_s"]
    return out


def report_records(root: Path) -> None:
    """The generation rate of the dataset ``root`` from its cost records (module docstring)."""
    cost = summarize_costs(root)
    if not cost["shards"]:
        raise SystemExit(f"{root} has no cost records (costs/*.jsonl)")
    summary = summarize_dataset(root)
    config = summary["config"]
    missing = config["num_scenes"] - summary["scenes"] - len(summary["skipped_seeds"])
    hours = missing / cost["seeds_per_cpu_hour"]
    RESULTS.mkdir(exist_ok=True)
    result = {"dataset": str(root), "cost": cost, "scene_seeds_missing": missing,
              "cpu_hours_missing": hours, "trial": config["trial_version"]}  # fmt: skip
    (RESULTS / "data_generation_records.json").write_text(json.dumps(result, indent=2))
    lines = [
        f"# Data generation, as recorded by the generator of `{root}`",
        "",
        f"Trial {config['trial_version']}; {cost['shards']} shards with a cost record "
        f"({cost['seeds']} scene seeds, {cost['cpu_hours']:.2f} CPU-hours of the processes "
        "that simulated them).",
        "",
        "| machine, workers | shards | scene seeds | CPU-hours | scene seeds per CPU-hour |",
        "|---|---|---|---|---|",
    ]
    for name, m in cost["machines"].items():
        lines.append(f"| {name} | {m['shards']} | {m['seeds']} | {m['cpu_hours']:.2f} | "
                     f"{m['seeds_per_cpu_hour']} |")  # fmt: skip
    lines += [
        f"| all | {cost['shards']} | {cost['seeds']} | {cost['cpu_hours']:.2f} | "
        f"**{cost['seeds_per_cpu_hour']}** |",
        "",
        f"{summary['scenes']} scenes on disk from {config['num_scenes']} scene seeds "
        f"({len(summary['skipped_seeds'])} skipped: no object in V or no feasible grasp); the "
        f"{missing} seeds left need about {hours:.1f} CPU-hours at this rate.",
        "",
        f"Run: `python benchmarks/data_generation.py --records {root}`",
    ]
    (RESULTS / "data_generation_records.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenes", type=int, default=24)
    parser.add_argument("--grasps", type=int, default=64)
    parser.add_argument("--shard-size", type=int, default=2)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--stage-scenes", type=int, default=4)
    parser.add_argument("--executors", default="in-process,local,ray")
    parser.add_argument("--records", default=None, help="report a dataset's cost records")
    args = parser.parse_args()
    if args.records:
        return report_records(Path(args.records))
    torch.set_num_threads(1)
    config = DatasetConfig(
        num_scenes=args.scenes,
        grasps_per_scene=args.grasps,
        scenes_per_shard=args.shard_size,
        seed=args.seed,
    )
    load_before = os.getloadavg()
    runs = {}
    for name in args.executors.split(","):
        executor, workers = ("local", 1) if name == "in-process" else (name, args.workers)
        runs[name] = run_executor(config, executor, workers)
        print(f"{name}: {runs[name]['wall_s']:.1f} s, {runs[name]['trials_per_s']:.1f} trials/s")
    shards = [r.pop("_shards") for r in runs.values()]
    identical = all(s == shards[0] for s in shards)
    first = next(iter(runs.values()))
    summary = first["summary"]
    total = sum(summary["reasons"].values())
    stages = stage_costs(config, args.stage_scenes)
    best = max(runs.values(), key=lambda r: r["trials_per_s"])
    result = {
        "config": vars(args),
        "cpu_count": os.cpu_count(),
        "load_average_before_after": [load_before[0], os.getloadavg()[0]],
        "executors": {k: {q: v for q, v in r.items() if q != "summary"} for k, r in runs.items()},
        "identical_shards": identical,
        "outcome_mix": {r: c / total for r, c in summary["reasons"].items()},
        "success_rate": summary["success_rate"],
        "skipped_scenes": len(summary["skipped_seeds"]),
        "bytes_per_scene": first["bytes"] / max(1, first["scenes"]),
        "volume_bytes_per_scene": first["volume_bytes"] / max(1, first["scenes"]),
        "trial_version": trial_version(),
        "stages_one_process": stages,
        "target": {
            "scenes": TARGET_SCENES,
            "grasps": TARGET_GRASPS,
            "hours_at_best_rate": TARGET_SCENES * TARGET_GRASPS / best["trials_per_s"] / 3600,
            "best_executor": max(runs, key=lambda k: runs[k]["trials_per_s"]),
            "repository_mb": TARGET_SCENES * first["bytes"] / max(1, first["scenes"]) / 1e6,
            "volume_cache_gb": TARGET_SCENES
            * first["volume_bytes"]
            / max(1, first["scenes"])
            / 1e9,
            "memory_gb_float32_volumes": TARGET_SCENES * 40**3 * 4 / 1e9,
        },
    }
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "data_generation.json").write_text(json.dumps(result, indent=2))
    lines = [
        f"# Data generation ({args.scenes} scenes x {args.grasps} grasps, train split, "
        f"{os.cpu_count()} cores)",
        "",
        f"Trial {result['trial_version']}.",
        "",
        "| executor | workers | wall (s) | trials / s | trials / s / core | scenes / core-hour |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for name, r in runs.items():
        lines.append(
            f"| {name} | {r['workers']} | {r['wall_s']:.1f} | {r['trials_per_s']:.1f} | "
            f"{r['trials_per_s_per_core']:.1f} | {r['scenes_per_core_hour']:.0f} |"
        )
    mix = ", ".join(f"{k} {v:.1%}" for k, v in result["outcome_mix"].items() if v > 0)
    lines += [
        "",
        f"Same shard bytes on every executor: {identical}. Outcome mix: {mix}; "
        f"success rate {result['success_rate']:.1%}; {result['skipped_scenes']} scenes skipped "
        f"(empty TSDF). Label shards (committed) {result['bytes_per_scene'] / 1e3:.1f} kB / scene, "
        f"volume cache {result['volume_bytes_per_scene'] / 1e3:.0f} kB / scene: "
        f"{result['target']['repository_mb']:.0f} MB in the repository for {TARGET_SCENES} "
        "scenes.",
        "",
        f"One process, per scene (mean of {stages['scenes']} scenes): scene + depth + TSDF "
        f"{stages['scene_depth_tsdf_s']:.2f} s, "
        f"{args.grasps} prior draws {stages['prior_draws_s']:.3f} s, {args.grasps} trials "
        f"{stages['trials_s']:.2f} s ({stages['per_trial_s'] * 1e3:.0f} ms / trial wall, "
        f"{stages['per_trial_cpu_s'] * 1e3:.0f} ms CPU: {1 / stages['per_trial_cpu_s']:.1f} "
        "trials / s / core on an idle core). All stages of a scene: "
        f"{stages['scene_cpu_s']:.1f} s CPU, **{stages['scenes_per_cpu_hour']:.0f} scenes per "
        "CPU-hour**.",
        "",
        f"Load average (1 min) before / after: {load_before[0]:.1f} / "
        f"{result['load_average_before_after'][1]:.1f} on {os.cpu_count()} cores (the machine "
        "is shared: wall-clock rates are below what idle cores give).",
        "",
        f"8,000 scenes x 64 grasps at the best rate here ({result['target']['best_executor']}): "
        f"{result['target']['hours_at_best_rate']:.1f} h; "
        f"{result['target']['repository_mb']:.0f} MB of label shards, "
        f"{result['target']['volume_cache_gb']:.2f} GB of volume cache, "
        f"{result['target']['memory_gb_float32_volumes']:.2f} GB of float32 volumes in memory.",
    ]
    (RESULTS / "data_generation.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
