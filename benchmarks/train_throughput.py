"""Training throughput of the grasp classifier against the bound set by its 3D CNN.

- bound: the voxel encoder alone (``network.VoxelEncoder``), forward + backward on batches of 32
  volumes (40^3), volumes / s, with 1 and 2 torch threads;
- epoch: one epoch of ``training.train_member`` (the full step: quarter turns, prior negatives,
  CNN, head on all M grasps and their negatives, Adam, and the validation pass), scenes / s of
  training data, on synthetic scenes (random volumes, boxes on the table, M grasps each), so the
  figure does not depend on a generated dataset; for the paper's head and for the default one
  with the hand view (``simulators.grasping.model.hand_view``: the TSDF read at 144 points per
  grasp), which the encoder-only bound does not include.

The target is an epoch within 1.5x of the bound (epoch scenes / s >= bound / 1.5).

Protocol. The cores here are shared, and their speed drifts by a factor of up to two within a
minute (the bound alone, measured twice in a row, gave 230 and 470 volumes / s). So each round
times the bound on as many volumes as the epoch's training scenes, one epoch, and the bound
again, back to back; the round's ratio is the epoch's time over the mean of the two bound
times, and the figure reported is the median ratio over the rounds, with its range. Rates
alone (volumes / s, scenes / s) are the best of the rounds.

Beside it, the step alone: one training step (gather, turn, CNN, head, backward, Adam) on a
batch of 32 scenes against the encoder's forward + backward on the same batch's volumes,
timed alternately in CPU time 12 times, median of the ratios. It leaves out the validation pass
and the epoch's bookkeeping, and it is steadier, because each pair is timed within a fraction
of a second.

Writes ``benchmarks/results/train_throughput.json`` and ``.md``.

    python benchmarks/train_throughput.py --scenes 320 --grasps 64
"""

# ruff: noqa: E402
import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse
import itertools
import json
import statistics
import time
from pathlib import Path

import torch

from sbi_manifold.inference import NRELoss
from simulators.grasping.model.batches import SceneTensors
from simulators.grasping.model.network import GraspNetworkConfig, GraspRatioNetwork, VoxelEncoder
from simulators.grasping.model.steps import batch_loss, prepare_batch, with_views
from simulators.grasping.model.training import TrainOptions, train_member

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


def encoder_bound(threads: int, volumes: int, batch: int = 32) -> float:
    """Seconds of the encoder's forward + backward on ``volumes`` volumes in batches of
    ``batch`` (after one warm-up step)."""
    torch.set_num_threads(threads)
    enc = VoxelEncoder(GraspNetworkConfig())
    grid = torch.rand(batch, 40, 40, 40) * 2 - 1
    enc(grid).sum().backward()
    start = time.perf_counter()
    for b in range(0, volumes, batch):
        enc.zero_grad()
        enc(grid[: min(batch, volumes - b)]).sum().backward()
    return time.perf_counter() - start


def epoch_seconds(
    scenes: SceneTensors, threads: int, options: TrainOptions, config: GraspNetworkConfig
) -> tuple[float, int]:
    """(seconds, training scenes) of one epoch of ``train_member`` (validation included, the
    network's set-up not)."""
    torch.set_num_threads(threads)
    _, history = train_member(scenes, options, config, 0)
    return history["epoch_seconds"][0], history["num_train"]


def step_ratio(scenes: SceneTensors, threads: int, config: GraspNetworkConfig, reps=12) -> dict:
    """Median over ``reps`` alternations of (training step) / (encoder on the same volumes),
    CPU time (module docstring)."""
    torch.set_num_threads(threads)
    options = TrainOptions(ensemble=1)
    torch.manual_seed(0)
    net = GraspRatioNetwork(config)
    optimizer = torch.optim.Adam(net.parameters(), 1e-3)
    scenes = with_views(scenes, net, options, "cpu")
    index = torch.arange(options.scenes_per_batch)
    turns = torch.randint(0, 4, (len(index),))
    ratios = []
    for r in range(reps + 2):
        start = time.process_time()
        batch, contexts, negatives, weights = prepare_batch(scenes, index, turns, options)
        loss = batch_loss(net, NRELoss(), batch, contexts, negatives, "cpu", weights)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        step = time.process_time() - start
        start = time.process_time()
        net.encoder.zero_grad()
        net.encoder(batch.grid.contiguous()).sum().backward()
        encoder = time.process_time() - start
        if r >= 2:  # warm-up
            ratios.append(step / encoder)
    return {"median": statistics.median(ratios), "min": min(ratios), "max": max(ratios)}


def paired_round(scenes, threads, options, config) -> dict:
    """Bound, epoch, bound, back to back (module docstring)."""
    num_train = len(scenes) - max(1, round(options.validation_fraction * len(scenes)))
    before = encoder_bound(threads, num_train)
    epoch, num_train = epoch_seconds(scenes, threads, options, config)
    after = encoder_bound(threads, num_train)
    bound = 0.5 * (before + after)
    return {"bound_s": bound, "epoch_s": epoch, "num_train": num_train, "ratio": epoch / bound}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--scenes", type=int, default=320)
    p.add_argument("--grasps", type=int, default=64)
    p.add_argument("--scenes-per-batch", type=int, default=32)
    p.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    p.add_argument("--repeats", type=int, default=7, help="paired rounds (median kept)")
    p.add_argument("--volume-dtype", default="float32", choices=("float32", "float16"))
    args = p.parse_args()
    scenes = synthetic_scenes(args.scenes, args.grasps)
    options = TrainOptions(
        ensemble=1,
        epochs=1,
        scenes_per_batch=args.scenes_per_batch,
        volume_dtype=args.volume_dtype,
    )
    if args.volume_dtype == "float16":
        scenes.grid = scenes.grid.half()
    rows = []
    heads = {
        "paper's head": GraspNetworkConfig(hand_view=None),
        "with hand view": GraspNetworkConfig(),
    }
    for threads, (head, config) in itertools.product(args.threads, heads.items()):
        epoch_seconds(scenes, threads, options, config)  # warm-up
        rounds = [paired_round(scenes, threads, options, config) for _ in range(args.repeats)]
        ratios = [r["ratio"] for r in rounds]
        step = step_ratio(scenes, threads, config)
        n = rounds[0]["num_train"]
        row = {
            "threads": threads,
            "head": head,
            "rounds": rounds,
            "bound_volumes_per_s": max(n / r["bound_s"] for r in rounds),
            "scenes_per_s": max(n / r["epoch_s"] for r in rounds),
            "train_scenes": n,
            "bound_over_epoch": statistics.median(ratios),
            "bound_over_epoch_min": min(ratios),
            "bound_over_epoch_max": max(ratios),
            "step_over_encoder": step["median"],
            "step_over_encoder_min": step["min"],
            "step_over_encoder_max": step["max"],
        }
        rows.append(row)
        print(
            f"{threads} thread(s), {head}: bound / epoch = {row['bound_over_epoch']:.2f} "
            f"(median of {len(rounds)} rounds, {min(ratios):.2f} to {max(ratios):.2f}); best "
            f"rates: encoder {row['bound_volumes_per_s']:.0f} volumes/s, epoch "
            f"{row['scenes_per_s']:.0f} scenes/s; step / encoder {step['median']:.2f}",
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
        f"included; {args.volume_dtype} volumes; the default head computes its hidden layers "
        "once per grasp for both outcomes. CPU, 2 cores shared with other work. Each of "
        f"{args.repeats} rounds times the bound on as many volumes as the epoch has training "
        "scenes, the epoch, and the bound again; the ratio is the epoch's time over the mean "
        "bound time, as a median over the rounds (range in brackets). Target: bound / epoch "
        "<= 1.5.",
        "",
        "| threads | head | bound / epoch, median (range) | step / encoder, median (range) | "
        "best encoder rate (volumes/s) | best epoch rate (scenes/s) |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['threads']} | {r['head']} | {r['bound_over_epoch']:.2f} "
            f"({r['bound_over_epoch_min']:.2f}-{r['bound_over_epoch_max']:.2f}) | "
            f"{r['step_over_encoder']:.2f} ({r['step_over_encoder_min']:.2f}-"
            f"{r['step_over_encoder_max']:.2f}) | "
            f"{r['bound_volumes_per_s']:.0f} | {r['scenes_per_s']:.0f} |"
        )
    (RESULTS / "train_throughput.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
