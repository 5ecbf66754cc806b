r"""The generated data in memory, grouped by scene, as ``ManifoldNRE`` takes it.

Augmentation (:func:`rotate_scenes`): a rotation :math:`R_k` by :math:`k \pi / 2` about the
vertical axis through the workspace centre maps the voxel grid onto itself, and the scene
distribution (table yaw, object yaw and position, and closely the ring of cameras) is
invariant under it, so :math:`(S, R_k h, R_k V)` is a draw of the same joint as
:math:`(S, h, V)`. ``GraspDataset.simulations(rotations=4)`` adds the three rotated copies of
every scene: four times the data, and a classifier that cannot learn a preferred direction in
the workspace from a few scenes.
"""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from sbi_manifold.rotations import quaternion_multiply
from simulators.grasping.context import UNIT_TOLERANCE, pack_context
from simulators.grasping.data.shards import (
    SHARD_KEYS,
    DatasetConfig,
    read_config,
    read_shard,
    read_shard_with_stamps,
    shard_path,
)
from simulators.grasping.data.sources import VolumeSource, rebuild_volumes
from simulators.grasping.data.volumes import volume_path
from simulators.grasping.hand.trial import REASONS
from simulators.grasping.simulator import SimulatorConfig

__all__ = ["rotate_scenes", "check_labels", "SceneBatch", "GraspDataset"]

SUCCESS = REASONS.index("success")


def _quarter_turn_quaternion(k: int) -> np.ndarray:
    angle = k * np.pi / 2
    return np.array([np.cos(angle / 2), 0.0, 0.0, np.sin(angle / 2)])


def rotate_scenes(
    k: int, tsdf: np.ndarray, pose: np.ndarray, bbox: np.ndarray, grasps: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Scenes and grasps turned by ``k`` quarter turns about the workspace's vertical axis.

    The workspace is centred on x = y = 0, so the turn (x, y) -> (-y, x) maps voxel centres onto
    voxel centres: ``grid'[i, j] = grid[j, N - 1 - i]`` (``np.rot90`` on the x, y axes).

    Args:
        k: number of quarter turns (counter-clockwise seen from above).
        tsdf: (S, N, N, N); pose: (S, 4) (x, y, z, yaw, yaw of an axis in [-pi/2, pi/2));
        bbox: (S, 2, 3); grasps: (S, M, 7).

    Returns:
        The turned ``(tsdf, pose, bbox, grasps)``, same shapes and dtypes.
    """
    k = int(k) % 4
    if k == 0:
        return tsdf, pose, bbox, grasps
    c, s = np.cos(k * np.pi / 2).round(), np.sin(k * np.pi / 2).round()
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    grid = np.ascontiguousarray(np.rot90(tsdf, k, axes=(1, 2)))
    new_pose = pose.astype(np.float64).copy()
    new_pose[:, :3] = pose[:, :3] @ rot.T
    new_pose[:, 3] = (pose[:, 3] + k * np.pi / 2 + np.pi / 2) % np.pi - np.pi / 2
    corners = bbox.astype(np.float64) @ rot.T
    new_bbox = np.stack([corners.min(axis=1), corners.max(axis=1)], axis=1)
    new_grasps = grasps.astype(np.float64).copy()
    new_grasps[..., :3] = grasps[..., :3] @ rot.T
    new_grasps[..., 3:] = quaternion_multiply(_quarter_turn_quaternion(k), grasps[..., 3:])
    return (
        grid.astype(tsdf.dtype),
        new_pose.astype(pose.dtype),
        new_bbox.astype(bbox.dtype),
        new_grasps.astype(grasps.dtype),
    )


def check_labels(path: Path, shard: dict[str, np.ndarray], config: DatasetConfig) -> None:
    """Check a label shard's arrays against the dataset's config: ``grasps (S, M, 7)`` with
    M = ``config.grasps_per_scene``, finite and with unit quaternions; ``success`` and
    ``reason (S, M)``, every reason an index into ``trial.REASONS`` and ``success`` true
    exactly where the reason is ``"success"``; ``pose (S, 4)`` and ``bbox (S, 2, 3)`` finite,
    low <= high.

    Raises:
        ValueError: naming the shard and what is wrong with it.
    """
    s, m = len(shard["seeds"]), config.grasps_per_scene
    shapes = {"grasps": (s, m, 7), "success": (s, m), "reason": (s, m), "pose": (s, 4),
              "bbox": (s, 2, 3)}  # fmt: skip
    problem = None
    for key, shape in shapes.items():
        if shard[key].shape != shape:
            problem = f"{key} has shape {shard[key].shape}, the dataset's config says {shape}"
            break
    if problem is None:
        grasps, bbox = shard["grasps"].astype(np.float64), shard["bbox"]
        if not all(np.isfinite(shard[key]).all() for key in ("grasps", "pose", "bbox")):
            problem = "its grasps, poses or boxes hold NaN or infinite values"
        elif (np.abs(np.linalg.norm(grasps[..., 3:], axis=-1) - 1.0) > UNIT_TOLERANCE).any():
            problem = "a grasp's quaternion is not unit norm"
        elif ((shard["reason"] < 0) | (shard["reason"] >= len(REASONS))).any():
            problem = f"an outcome reason is not an index into {REASONS}"
        elif not np.array_equal(shard["success"] != 0, shard["reason"] == SUCCESS):
            problem = "a trial's success disagrees with its reason"
        elif (bbox[:, 0] > bbox[:, 1]).any():
            problem = "an object box has a low corner above its high corner"
    if problem is not None:
        raise ValueError(
            f"shard {str(path)!r} is corrupt: {problem}; delete it and run the generation "
            "again to rewrite it"
        )


@dataclass
class SceneBatch:
    """Grasps of several scenes: ``contexts (U, C)`` packed scenes, ``theta (B, 7)`` grasps,
    ``x (B, 1)`` outcomes S (float 0/1) and ``context_index (B,)`` into ``contexts``."""

    contexts: Tensor
    theta: Tensor
    x: Tensor
    context_index: Tensor


class GraspDataset(torch.utils.data.Dataset):
    """A generated dataset in memory, one item per scene.

    Args:
        root: the folder written by :func:`generate_dataset`.
        allow_incomplete: accept a folder whose generation has not finished.
        max_scenes: use the first ``max_scenes`` scenes alone (the shards in order, the last
            one cut), all of whose shards must be present: a fixed set of scenes, whatever a
            generation still running has written beyond them. None: every scene present.
        first_scene: leave out the scenes before this one (in the same order): scenes
            ``[first_scene, max_scenes)`` are read, e.g. the held-out scenes after a training
            set's. The shards wholly before it are read for their seeds alone, and their
            volumes are neither rebuilt nor loaded.
        rebuild: remake the volumes missing from the ``volumes/`` cache from their scene
            seeds (about 0.35 s a scene), check them against the label shards' digests and
            cache them; False: a missing volume is an error.
        show_progress: a progress bar while volumes are rebuilt.
        workers: processes that rebuild volumes (one shard each at a time).

    Attributes:
        config: its :class:`DatasetConfig`.
        seeds: (S,) scene seeds; the other arrays are the shards' concatenated in scene order:
            ``tsdf (S, N, N, N)``, ``pose (S, 4)``, ``bbox (S, 2, 3)``, ``grasps (S, M, 7)``,
            ``success (S, M)``, ``reason (S, M)``, ``objects (S,)``.
        codes: {code version: scenes} of the scenes read: the code that labelled them
            (:func:`~simulators.grasping.data.provenance.code_version`).

    ``dataset[j]`` is a :class:`SceneBatch` of scene j alone; :meth:`batches` groups scenes.

    Raises:
        FileNotFoundError: no dataset in ``root``; ValueError: a corrupt or missing shard (one
            whose arrays do not fit the config: :func:`check_labels`), or a volume that does
            not match its digest (the scene and what differs are named).
    """

    def __init__(
        self,
        root: str | os.PathLike,
        allow_incomplete: bool = False,
        max_scenes: int | None = None,
        rebuild: bool = True,
        show_progress: bool = True,
        workers: int = 1,
        first_scene: int = 0,
    ) -> None:
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        if isinstance(first_scene, bool) or not isinstance(first_scene, int) or first_scene < 0:
            raise ValueError(f"first_scene must be an integer >= 0, got {first_scene!r}")
        if max_scenes is not None and first_scene >= max_scenes:
            raise ValueError(
                f"first_scene = {first_scene} leaves no scene below max_scenes = {max_scenes}"
            )
        self.root = Path(root)
        self.config = read_config(self.root)
        if max_scenes is not None and not 1 <= max_scenes <= self.config.num_scenes:
            raise ValueError(
                f"max_scenes must lie in 1..{self.config.num_scenes} (the dataset's scenes), "
                f"got {max_scenes}"
            )
        paths, counts, codes, shards = [], [], [], []
        for k in range(self.config.num_shards):
            if max_scenes is not None and sum(counts) >= max_scenes:
                break
            path = shard_path(self.root, k)
            if not path.is_file():
                if allow_incomplete and max_scenes is None:
                    continue
                raise ValueError(
                    f"dataset {str(self.root)!r} is incomplete: {path.name} is missing; run "
                    "the generation again to finish it"
                    + ("" if max_scenes is None else f" (its first {max_scenes} scenes)")
                )
            seeds, stamps = read_shard_with_stamps(path, keys=("seeds",))
            if stamps.trial != self.config.trial_version:
                raise ValueError(
                    f"shard {str(path)!r} was labelled by trial {stamps.trial}, the dataset "
                    f"{str(self.root)!r} by trial {self.config.trial_version}: one dataset "
                    "holds one trial's labels"
                )
            paths.append(path)
            counts.append(len(seeds["seeds"]))
            codes.append(stamps.code)
            shards.append(k)
        if max_scenes is not None:
            if sum(counts) < max_scenes:
                raise ValueError(
                    f"dataset {str(self.root)!r} holds {sum(counts)} scenes, fewer than "
                    f"max_scenes = {max_scenes}"
                )
            counts[-1] -= sum(counts) - max_scenes  # the last shard, cut
        # the scenes of shard i before first_scene are left out: its rows [starts[i], counts[i])
        before = np.cumsum([0, *counts[:-1]])
        starts = [int(min(c, max(0, first_scene - b))) for b, c in zip(before, counts, strict=True)]
        if sum(counts) - sum(starts) == 0:
            raise ValueError(
                f"dataset {str(self.root)!r} holds no scenes"
                + (f" from scene {first_scene} on ({sum(counts)} in all)" if first_scene else "")
            )
        # V is filled in place, shard by shard: the peak memory is the dataset and one shard
        # (2 GB for 8,000 scenes at N = 40), not twice the dataset as a concatenation would be
        missing = [k for k, c, a in zip(shards, counts, starts, strict=True)
                   if c > a and not volume_path(self.root, k).is_file()]  # fmt: skip
        if missing and not rebuild:
            raise ValueError(
                f"dataset {str(self.root)!r} has no cached volumes for shards {missing}; "
                "read it with rebuild=True to remake them from the scene seeds"
            )
        rebuild_volumes(self.root, self.config, missing, workers, show_progress)
        volumes = VolumeSource(self.root, SimulatorConfig().resolution)
        kept = sum(counts) - sum(starts)
        tsdf = np.empty((kept, volumes.resolution, *(volumes.resolution,) * 2), np.float32)
        small, offset = {key: [] for key in SHARD_KEYS}, 0
        self.codes: dict[str, int] = {}
        for k, path, count, start, code in zip(shards, paths, counts, starts, codes, strict=True):
            if start == count:
                continue
            self.codes[code] = self.codes.get(code, 0) + count - start
            shard = read_shard(path)
            if len(shard["seeds"]) < count:
                raise ValueError(f"shard {str(path)!r} changed while it was read")
            check_labels(path, shard, self.config)
            tsdf[offset : offset + count - start] = volumes.of_shard(k, shard)[start:count]
            offset += count - start
            for key in small:
                small[key].append(shard[key][start:count])
        self.tsdf = tsdf
        for key, parts in small.items():
            setattr(self, key, np.concatenate(parts))

    def __len__(self) -> int:
        return len(self.seeds)

    def contexts(self) -> Tensor:
        """Packed scene contexts (S, N^3 + 10) (``context.pack_context``)."""
        return pack_context(self.tsdf, self.pose, self.bbox[:, 0], self.bbox[:, 1])

    def simulations(self, rotations: int = 1) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """``(theta (R S M, 7), x (R S M, 1), contexts (R S, C), context_index (R S M,))``, the
        arguments of ``ManifoldNRE.append_simulations(theta, x, contexts, context_index)``.

        Args:
            rotations: R in {1, 2, 4}: also the scenes turned by multiples of 2 pi / R about
                the vertical axis (:func:`rotate_scenes`), each a scene of its own.
        """
        if rotations not in (1, 2, 4):
            raise ValueError(f"rotations must be 1, 2 or 4, got {rotations}")
        s, m = self.success.shape
        thetas, contexts = [], []
        for r in range(rotations):
            grid, pose, bbox, grasps = rotate_scenes(
                r * 4 // rotations, self.tsdf, self.pose, self.bbox, self.grasps
            )
            thetas.append(torch.as_tensor(grasps.reshape(s * m, 7)))
            contexts.append(pack_context(grid, pose, bbox[:, 0], bbox[:, 1]))
        x = torch.as_tensor(self.success.reshape(s * m, 1).astype(np.float32))
        index = torch.arange(rotations * s).repeat_interleave(m)
        return torch.cat(thetas), x.repeat(rotations, 1), torch.cat(contexts), index

    def __getitem__(self, j: int) -> SceneBatch:
        return self._batch(np.array([j]))

    def _batch(self, scenes: np.ndarray) -> SceneBatch:
        m = self.success.shape[1]
        contexts = pack_context(
            self.tsdf[scenes], self.pose[scenes], self.bbox[scenes, 0], self.bbox[scenes, 1]
        )
        theta = torch.as_tensor(self.grasps[scenes].reshape(-1, 7))
        x = torch.as_tensor(self.success[scenes].reshape(-1, 1).astype(np.float32))
        return SceneBatch(contexts, theta, x, torch.arange(len(scenes)).repeat_interleave(m))

    def batches(
        self, scenes_per_batch: int, seed: int = 0, shuffle: bool = True
    ) -> Iterator[SceneBatch]:
        """Batches of ``scenes_per_batch`` whole scenes (in a seeded random order)."""
        if scenes_per_batch < 1:
            raise ValueError(f"scenes_per_batch must be >= 1, got {scenes_per_batch}")
        order = np.arange(len(self))
        if shuffle:
            order = np.random.default_rng(seed).permutation(order)
        for b in range(0, len(order), scenes_per_batch):
            yield self._batch(order[b : b + scenes_per_batch])

    def reason_counts(self) -> dict[str, int]:
        """Number of grasps per outcome reason."""
        counts = Counter(REASONS[int(r)] for r in self.reason.ravel())
        return {r: counts[r] for r in REASONS}
