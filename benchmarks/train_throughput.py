"""Training throughput of the grasp classifier against the bound set by its 3D CNN.

- bound: the voxel encoder alone (``network.VoxelEncoder``), forward + backward on batches of 32
  volumes (40^3), volumes / s, with 1 and 2 torch threads;
- epoch: one epoch of ``training.train_member`` (the full step: quarter turns, prior negatives,
  CNN, head on all M grasps and their negatives, Adam, and the validation pass), scenes / s of
  training data, on synthetic scenes (random volumes, boxes on the table, M grasps each), so the
  figure does not depend on a generated dataset; for the paper's head and for the default one
  with the hand view (``simulators.grasping.hand_view``: the TSDF read at 144 points per
  grasp), which the encoder-only bound does not include.

The target is an epoch within 1.5x of the bound (epoch scenes / s >= bound / 1.5). Writes
``benchmarks/results/train_throughput.json`` and ``.md``.

    python benchmarks/train_throughput.py --scenes 320 --grasps 64
"""

# ruff: noqa: E402
import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse
import itertools
import json
import time
from pathlib import Path

import torch

from simulators.grasping.batches import SceneTensors
from simulators.grasping.network import GraspNetworkConfig, VoxelEncoder
from simulators.grasping.training import TrainOptions, train_member

RESULTS = Path(__file__).parent / "results"


def synthetic_scenes(num: int, grasps: int, resolution: int = 40, seed: int = 0) -> SceneTensors:
    """Random volumes in [-1, 1], boxes of 2-8 cm on the table, grasps inside them, 10% success."""
    g = torch.Generator().manual_seed(seed)
    grid = torch.rand(num, resolution, resolution, resolution, generator=g) * 2 - 1
    centre = (torch.rand(num, 3, generator=g) - 0.5) * torch.tensor([0.2, 0.2, 0.0])
    half = 0.01 + 0.03 * torch.rand(num, 3, generator=g)
    centre[:, 2] = half[:, 2]
    pose = torch.cat([centre, torch.rand(num, 1, generator=g) - 0.5], dim=1)
    pos = centre[:, None] + half[:, None] * (2 * torch.rand(num, grasps, 3, generator=g) - 1)
    q = torch.randn(num, grasps, 4, generator=g)
    q = q / q.norm(dim=-1, keepdim=True)
    success = (torch.rand(num, grasps, generator=g) < 0.1).float()
    return SceneTensors(grid, pose, centre - half, centre + half, torch.cat([pos, q], -1), success)


def encoder_bound(threads: int, batch: int = 32, repeats: int = 12) -> float:
    """Volumes / s of the encoder's forward + backward (after 3 warm-up steps)."""
    torch.set_num_threads(threads)
    enc = VoxelEncoder(GraspNetworkConfig())
    grid = torch.rand(batch, 40, 40, 40) * 2 - 1
    for _ in range(3):
        enc(grid).sum().backward()
    start, cpu = time.perf_counter(), time.process_time()
    for _ in range(repeats):
        enc.zero_grad()
        enc(grid).sum().backward()
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    return {"wall": batch * repeats / wall, "cpu": batch * repeats / cpu}


def epoch_rate(
    scenes: SceneTensors, threads: int, options: TrainOptions, config: GraspNetworkConfig
) -> dict:
    """Scenes / s of training data in the fastest epoch of ``train_member``."""
    torch.set_num_threads(threads)
    cpu = time.process_time()
    _, history = train_member(scenes, options, config, 0)
    cpu = (time.process_time() - cpu) / history["epochs"]  # setup included: conservative
    seconds = min(history["epoch_seconds"])
    return {
        "seconds_per_epoch": seconds,
        "train_scenes": history["num_train"],
        "scenes_per_s": history["num_train"] / seconds,
        "cpu_seconds_per_epoch": cpu,
        "scenes_per_cpu_s": history["num_train"] / cpu,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--scenes", type=int, default=320)
    p.add_argument("--grasps", type=int, default=64)
    p.add_argument("--scenes-per-batch", type=int, default=32)
    p.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    p.add_argument("--repeats", type=int, default=3, help="alternating repeats, best kept")
    p.add_argument("--volume-dtype", default="float32", choices=("float32", "float16"))
    args = p.parse_args()
    scenes = synthetic_scenes(args.scenes, args.grasps)
    options = TrainOptions(
        ensemble=1,
        epochs=3,
        scenes_per_batch=args.scenes_per_batch,
        volume_dtype=args.volume_dtype,
        stop_after_epochs=10,
    )
    if args.volume_dtype == "float16":
        scenes.grid = scenes.grid.half()
    rows = []
    heads = {
        "paper's head": GraspNetworkConfig(hand_view=None),
        "with hand view": GraspNetworkConfig(),
    }
    for threads, (head, config) in itertools.product(args.threads, heads.items()):
        # The cores are shared: alternate the two measurements and keep the best of each, the
        # figure least disturbed by other work.
        bounds, epochs = [], []
        for _ in range(args.repeats):
            bounds.append(encoder_bound(threads))
            epochs.append(epoch_rate(scenes, threads, options, config))
        bound = max(b["wall"] for b in bounds)
        epoch = max(epochs, key=lambda e: e["scenes_per_s"])
        row = {"threads": threads, "head": head, "bound_volumes_per_s": bound, **epoch}
        row["bound_over_epoch"] = bound / epoch["scenes_per_s"]
        # CPU time is not stretched by other processes on the shared cores (one thread only)
        row["bound_volumes_per_cpu_s"] = max(b["cpu"] for b in bounds)
        row["scenes_per_cpu_s"] = max(e["scenes_per_cpu_s"] for e in epochs)
        row["bound_over_epoch_cpu"] = row["bound_volumes_per_cpu_s"] / row["scenes_per_cpu_s"]
        rows.append(row)
        print(
            f"{threads} thread(s), {head}: encoder bound {bound:.0f} volumes/s, epoch "
            f"{epoch['scenes_per_s']:.0f} scenes/s ({epoch['seconds_per_epoch']:.1f} s for "
            f"{epoch['train_scenes']} scenes), bound / epoch = {row['bound_over_epoch']:.2f}; "
            f"per CPU second {row['bound_volumes_per_cpu_s']:.0f} / "
            f"{row['scenes_per_cpu_s']:.0f} = {row['bound_over_epoch_cpu']:.2f}",
            flush=True,
        )
    payload = {
        "scenes": args.scenes,
        "grasps_per_scene": args.grasps,
        "scenes_per_batch": args.scenes_per_batch,
        "volume_dtype": args.volume_dtype,
        "repeats": args.repeats,
        "rows": rows,
        "torch": torch.__version__,
    }
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "train_throughput.json").write_text(json.dumps(payload, indent=2))
    lines = [
        "# Training throughput (benchmarks/train_throughput.py)",
        "",
        f"Encoder bound: VoxelEncoder forward + backward, batches of 32 volumes of 40^3. Epoch: "
        f"training.train_member on {args.scenes} synthetic scenes x {args.grasps} grasps (90% "
        f"train), {args.scenes_per_batch} scenes per step, one negative per grasp (the outcome "
        f"of another trial of its scene), a random quarter turn per scene, validation pass "
        f"included; "
        f"{args.volume_dtype} volumes. "
        f"CPU, 2 cores shared with other work: best of {args.repeats} alternating repeats. "
        "Target: bound / epoch <= 1.5.",
        "",
        "Per CPU second: the same rates divided by the process's CPU time instead of wall "
        "time (with 2 threads that counts both).",
        "",
        "| threads | head | encoder bound (volumes/s) | epoch (scenes/s) | s / epoch | "
        "bound / epoch | bound / epoch per CPU s |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['threads']} | {r['head']} | {r['bound_volumes_per_s']:.0f} | "
            f"{r['scenes_per_s']:.0f} | "
            f"{r['seconds_per_epoch']:.1f} | {r['bound_over_epoch']:.2f} | "
            f"{r['bound_over_epoch_cpu']:.2f} |"
        )
    (RESULTS / "train_throughput.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
