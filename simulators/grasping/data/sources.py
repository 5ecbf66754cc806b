"""Where a dataset's volumes V come from when it is read: its ``volumes/`` cache, or rebuilt
from the scene seeds (:mod:`simulators.grasping.data.volumes`).

:func:`rebuild_volumes` remakes the volume files of the shards whose cache is missing, one
shard per task, in this process or a pool of ``workers`` processes (each with its own
simulator): every V is checked against the digest its label shard recorded, and a mismatch
stops the run with a :class:`VolumeMismatchError` naming the scene, its object and what differs
between the machine that generated the dataset and this one. :class:`VolumeSource` hands the
checked volumes of each shard to :class:`~simulators.grasping.data.dataset.GraspDataset`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from simulators.grasping.data.executors import init_worker, simulator_for
from simulators.grasping.data.shards import (
    DatasetConfig,
    read_json,
    read_shard,
    shard_path,
    write_bytes_atomic,
)
from simulators.grasping.data.volumes import (
    encode_volumes,
    environment_differences,
    read_volumes,
    volume_digest,
    volume_path,
)

__all__ = ["VolumeMismatchError", "rebuild_volumes", "VolumeSource"]


class VolumeMismatchError(ValueError):
    """A volume V that is not the one its label shard was generated with."""


def _mismatch(root: Path, seed: int, obj: str, where: str) -> VolumeMismatchError:
    recorded = read_json(Path(root) / "dataset.json").get("environment")
    return VolumeMismatchError(
        f"scene seed {seed} ({obj}) of {str(root)!r}: {where} does not match the digest its "
        f"label shard recorded; what differs from the machine that generated it: "
        f"{environment_differences(recorded)}"
    )


def _rebuild_shard(task: tuple[DatasetConfig, str, int]) -> tuple[int, bytes]:
    """The volume file of shard ``k``, every V remade from its seed and checked."""
    config, root, k = task
    labels = read_shard(shard_path(Path(root), k), keys=("seeds", "digests", "objects"))
    sim = simulator_for(config)
    grids = []
    for seed, digest, obj in zip(labels["seeds"], labels["digests"], labels["objects"],
                                 strict=True):  # fmt: skip
        grid = sim.sample_scene(int(seed)).tsdf
        if volume_digest(grid) != str(digest):
            raise _mismatch(Path(root), int(seed), str(obj), "its V rebuilt from the seed")
        grids.append(grid)
    return k, encode_volumes([int(s) for s in labels["seeds"]], grids, sim.config.resolution)


def rebuild_volumes(
    root: str | os.PathLike,
    config: DatasetConfig,
    shards: Sequence[int],
    workers: int = 1,
    show_progress: bool = True,
) -> None:
    """Remake the volume files of ``shards`` into ``root/volumes`` (module docstring).

    Raises:
        VolumeMismatchError: a rebuilt V differs from the one the dataset was generated with.
    """
    from tqdm.auto import tqdm

    root = Path(root)
    shards = list(shards)
    if not shards:
        return
    tasks = [(config, str(root), k) for k in shards]
    bar = tqdm(total=len(shards), unit="shard", desc=f"rebuilding the volumes of {root.name}",
               disable=not show_progress)  # fmt: skip
    volume_path(root, 0).parent.mkdir(exist_ok=True)
    try:
        if workers <= 1 or len(shards) == 1:
            results = map(_rebuild_shard, tasks)
            for k, data in results:
                write_bytes_atomic(volume_path(root, k), data)
                bar.update()
            return
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(min(workers, len(shards)), init_worker) as pool:
            for k, data in pool.imap_unordered(_rebuild_shard, tasks):
                write_bytes_atomic(volume_path(root, k), data)
                bar.update()
    finally:
        bar.close()


class VolumeSource:
    """The checked volumes of a dataset's shards, read from its cache.

    Args:
        root: the dataset folder.
        resolution: N of V, for shards without scenes.
    """

    def __init__(self, root: Path, resolution: int) -> None:
        self.root, self.resolution = Path(root), int(resolution)

    def of_shard(self, k: int, labels: dict[str, np.ndarray]) -> np.ndarray:
        """V ``(S, N, N, N)`` of shard ``k`` with label arrays ``labels`` (seeds, digests,
        objects), checked against the digests.

        Raises:
            ValueError: the volume file is missing or holds other scenes.
            VolumeMismatchError: a V is not the one the labels were generated with.
        """
        path = volume_path(self.root, k)
        seeds = labels["seeds"]
        if not len(seeds):
            n = self.resolution
            return np.zeros((0, n, n, n), dtype=np.float32)
        if not path.is_file():
            raise ValueError(f"{str(path)!r} is missing: rebuild the volumes from the seeds")
        cached_seeds, grids = read_volumes(path)
        if not np.array_equal(cached_seeds[: len(seeds)], seeds):
            raise ValueError(
                f"{str(path)!r} holds the volumes of other scenes than its label shard; delete "
                "it and it is rebuilt from the seeds"
            )
        for grid, seed, digest, obj in zip(grids, seeds, labels["digests"], labels["objects"],
                                           strict=False):  # fmt: skip
            if volume_digest(grid) != str(digest):
                raise _mismatch(
                    self.root, int(seed), str(obj),
                    f"its V in the cache {str(path)!r} (delete the file to rebuild it)",
                )  # fmt: skip
        return grids
