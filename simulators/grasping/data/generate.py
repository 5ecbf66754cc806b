r"""Generation of the training data (``sbi-grasp generate``): simulate scenes and their prior
grasps, and store them by scene in shards (:mod:`simulators.grasping.data.shards`).

For scene :math:`j` (seed ``scene_seed(j)``) the simulator draws the latent :math:`z`, renders
the depth images and fuses :math:`V`; then :math:`M` grasps :math:`h_{jk} \sim p(h \mid V_j)`
are drawn and simulated, :math:`S_{jk} \sim p(S \mid h_{jk}, z_j)`.
"""

from __future__ import annotations

import os
from collections import Counter
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from simulators.grasping.data.shards import (
    DatasetConfig,
    read_config,
    read_shard,
    scene_seed,
    shard_path,
    write_json_atomic,
    write_shard,
)
from simulators.grasping.simulator import GraspSimulator
from simulators.grasping.hand.trial import REASONS

__all__ = ["generate_dataset", "summarize_dataset"]


def _simulate_scene(sim, seed: int, num_grasps: int) -> dict:
    """One scene and its M simulated prior grasps (grasps seeded by the scene seed)."""
    scene = sim.sample_scene(seed)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        hs = sim.prior(scene).sample((num_grasps,)).double().numpy()
    outcomes = sim.simulate_many(hs, scene)
    return {
        "seed": seed,
        "tsdf": np.asarray(scene.tsdf, dtype=np.float32),
        "pose": np.asarray(scene.object_pose, dtype=np.float32),
        "bbox": np.stack([scene.bbox[0], scene.bbox[1]]).astype(np.float64),
        "grasps": hs.astype(np.float32),
        "success": np.array([o.success for o in outcomes], dtype=bool),
        "reason": np.array([REASONS.index(o.reason) for o in outcomes], dtype=np.int8),
        "object": scene.latent.object_name,
    }


def generate_dataset(root: str | os.PathLike, config: DatasetConfig | None = None,
                     max_shards: int | None = None, show_progress: bool = True,
                     simulator=None) -> dict:
    """Generate (or resume) a dataset in the folder ``root``.

    Args:
        root: the dataset folder (created).
        config: what to generate; a folder holding another config is refused.
        max_shards: write at most this many new shards, then return (to budget a run or to
            test resuming); ``None`` writes all missing ones.
        show_progress: a tqdm bar over scenes.
        simulator: a ``GraspSimulator`` to use (default: a new one on ``config.object_set``).

    Returns:
        The summary (also written to ``dataset.json`` once every shard exists): scenes, grasps,
        skipped seeds, success rate, outcome-reason counts, ``complete``.

    Raises:
        ValueError: ``root`` holds a dataset with a different config, or a corrupt shard.
    """
    from tqdm.auto import tqdm


    config = config or DatasetConfig()
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    if (root / "dataset.json").is_file():
        existing = read_config(root)
        if existing != config:
            raise ValueError(f"{str(root)!r} holds a dataset with a different config "
                             f"({existing}; asked for {config}): use another folder or the same "
                             "options")
    else:
        write_json_atomic(root / "dataset.json", {"config": asdict(config), "complete": False})
    missing = [k for k in range(config.num_shards) if not shard_path(root, k).is_file()]
    todo = missing if max_shards is None else missing[: max(0, int(max_shards))]
    own = simulator is None
    sim = GraspSimulator(config.object_set) if own else simulator
    try:
        bar = tqdm(total=sum(len(config.shard_scenes(k)) for k in todo), unit="scene",
                   desc=f"generating {root.name}", disable=not show_progress)
        for shard in todo:
            scenes, skipped = [], []
            for j in config.shard_scenes(shard):
                seed = scene_seed(config.seed, j)
                try:
                    scenes.append(_simulate_scene(sim, seed, config.grasps_per_scene))
                except ValueError:  # the TSDF shows no object: the scene has no prior
                    skipped.append(seed)
                bar.update(1)
            write_shard(shard_path(root, shard), scenes, skipped,
                         sim.config.resolution, config.grasps_per_scene)
        bar.close()
    finally:
        if own:
            sim.close()
    return summarize_dataset(root)


def summarize_dataset(root: str | os.PathLike) -> dict:
    """Summary of the shards on disk (and ``dataset.json`` updated when all exist)."""
    root = Path(root)
    config = read_config(root)
    present = [k for k in range(config.num_shards) if shard_path(root, k).is_file()]
    counts: Counter = Counter()
    scenes = grasps = 0
    skipped: list[int] = []
    for k in present:
        shard = read_shard(shard_path(root, k))
        scenes += len(shard["seeds"])
        grasps += shard["reason"].size
        counts.update(REASONS[int(r)] for r in shard["reason"].ravel())
        skipped += [int(s) for s in shard["skipped"]]
    summary = {
        "config": asdict(config),
        "complete": len(present) == config.num_shards,
        "shards": len(present),
        "scenes": scenes,
        "grasps": grasps,
        "skipped_seeds": skipped,
        "success_rate": counts["success"] / grasps if grasps else 0.0,
        "reasons": {r: counts[r] for r in REASONS},
    }
    if summary["complete"]:
        write_json_atomic(root / "dataset.json", summary)
    return summary


