r"""Batches of whole scenes for training the grasp classifier: the data as contiguous tensors,
quarter turns about the vertical, and negatives taken from the same scene.

Augmentation: a rotation :math:`R_k` by :math:`k \pi / 2` about the vertical axis through the
workspace centre maps the voxel grid onto itself, and the scene distribution is invariant under
it (see :mod:`simulators.grasping.data.dataset`), so :math:`(S, R_k h, R_k V)` is a draw of the
same joint as :math:`(S, h, V)`. :func:`rotate_batch` turns a batch by one random quarter turn
per scene with a few tensor operations, instead of storing four copies of every volume.

Negatives (:func:`scene_negatives`): the grasps of a scene are i.i.d. draws of
:math:`p(h \mid V_j)`, so pairing the grasp :math:`h_{jk}` with the outcome :math:`S_{jl},
l \ne k`, of another trial of the same scene gives a draw of
:math:`p(S \mid V_j)\, p(h \mid V_j)`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from sbi_manifold.rotations import quaternion_multiply

__all__ = ["SceneTensors", "rotate_batch", "training_batch", "scene_negatives"]


@dataclass
class SceneTensors:
    """A dataset as contiguous tensors: ``grid (S, N, N, N)``, ``pose (S, 4)``, ``low (S, 3)``,
    ``high (S, 3)``, ``grasps (S, M, 7)``, ``success (S, M)`` float 0/1, and optionally the
    grasps' hand views ``views (S, M, Q)`` read once (``GraspRatioNetwork.views``). A view is
    read in the grasp's frame, so a quarter turn of the scene (grid and grasp turned together)
    leaves it unchanged: the turns of :func:`rotate_batch` keep it as it is."""

    grid: Tensor
    pose: Tensor
    low: Tensor
    high: Tensor
    grasps: Tensor
    success: Tensor
    views: Tensor | None = None

    @classmethod
    def from_dataset(cls, dataset, volume_dtype: str = "float32") -> SceneTensors:
        """From a ``GraspDataset`` (its ``tsdf``, ``pose``, ``bbox``, ``grasps``, ``success``)."""
        dtype = getattr(torch, volume_dtype)
        bbox = torch.as_tensor(np.asarray(dataset.bbox, dtype=np.float32))
        return cls(
            grid=torch.as_tensor(np.ascontiguousarray(dataset.tsdf)).to(dtype).contiguous(),
            pose=torch.as_tensor(np.asarray(dataset.pose, dtype=np.float32)),
            low=bbox[:, 0].contiguous(),
            high=bbox[:, 1].contiguous(),
            grasps=torch.as_tensor(np.asarray(dataset.grasps, dtype=np.float32)),
            success=torch.as_tensor(np.asarray(dataset.success, dtype=np.float32)),
        )

    def __len__(self) -> int:
        return len(self.grid)

    def take(self, index: Tensor) -> SceneTensors:
        """The scenes ``index`` (volumes as float32)."""
        return SceneTensors(
            self.grid[index].float(), self.pose[index], self.low[index], self.high[index],
            self.grasps[index], self.success[index],
            None if self.views is None else self.views[index],
        )  # fmt: skip

    def contexts(self) -> Tensor:
        """Packed contexts ``(U, N^3 + 10)`` (``context.pack_context``'s layout)."""
        flat = self.grid.reshape(len(self.grid), -1).float()
        return torch.cat([flat, self.pose, self.low, self.high], dim=1)


def _quarter_turns(k: Tensor) -> tuple[Tensor, Tensor]:
    """Rotation matrices ``(U, 3, 3)`` about z by ``k pi / 2`` and their quaternions ``(U, 4)``."""
    angle = k.double() * (math.pi / 2)
    c, s = torch.cos(angle).round(), torch.sin(angle).round()
    zero, one = torch.zeros_like(c), torch.ones_like(c)
    rot = torch.stack([c, -s, zero, s, c, zero, zero, zero, one], dim=-1).reshape(-1, 3, 3)
    quat = torch.stack([torch.cos(angle / 2), zero, zero, torch.sin(angle / 2)], dim=-1)
    return rot.float(), quat.float()


def _turn_grids(grids: Tensor, k: Tensor, out: Tensor) -> None:
    """``out[j] = rot90(grids[j], k[j])`` in the x, y axes: ``out[j][i, l] = grids[j][l, N-1-i]``
    for one quarter turn."""
    for turns in range(4):
        sel = torch.nonzero(k == turns).squeeze(1)
        if len(sel) == len(k):
            out.copy_(torch.rot90(grids, turns, dims=(1, 2)) if turns else grids)
        elif len(sel):
            out.index_copy_(0, sel, torch.rot90(grids[sel], turns, dims=(1, 2)).to(out.dtype))


def _turn_scene_parts(batch: SceneTensors, k: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Pose, box corners and grasps of ``batch`` turned by ``k`` quarter turns."""
    rot, quat = _quarter_turns(k)
    pose = batch.pose.clone()
    pose[:, :3] = torch.einsum("uij,uj->ui", rot, batch.pose[:, :3])
    pose[:, 3] = torch.remainder(batch.pose[:, 3] + k * (math.pi / 2) + math.pi / 2, math.pi)
    pose[:, 3] -= math.pi / 2
    low = torch.einsum("uij,uj->ui", rot, batch.low)
    high = torch.einsum("uij,uj->ui", rot, batch.high)
    grasps = torch.cat(
        [
            torch.einsum("uij,umj->umi", rot, batch.grasps[..., :3]),
            quaternion_multiply(quat[:, None], batch.grasps[..., 3:]),
        ],
        dim=-1,
    )
    return pose, torch.minimum(low, high), torch.maximum(low, high), grasps


def rotate_batch(batch: SceneTensors, k: Tensor) -> SceneTensors:
    r"""Scene ``j`` of the batch turned by ``k[j]`` quarter turns about the workspace's vertical
    axis, the tensor version of :func:`simulators.grasping.data.dataset.rotate_scenes`:
    ``grid'[i, j] = grid[j, N - 1 - i]``, positions :math:`R_k x`, quaternions
    :math:`q_k \otimes q`, yaw :math:`+ k\pi/2` (wrapped to :math:`[-\pi/2, \pi/2)`), the box
    the min/max of its turned corners.

    Args:
        batch: ``U`` scenes; k: ``(U,)`` integers.
    """
    k = k.long() % 4
    grid = torch.empty_like(batch.grid)
    _turn_grids(batch.grid, k, grid)
    return SceneTensors(grid, *_turn_scene_parts(batch, k), batch.success, batch.views)


def training_batch(
    scenes: SceneTensors, index: Tensor, k: Tensor | None
) -> tuple[SceneTensors, Tensor]:
    """Scenes ``index`` turned by ``k`` (None: not turned) and their packed contexts ``(U, C)``;
    the volumes are copied once, straight into the contexts (the batch's ``grid`` is a view)."""
    u, n = len(index), scenes.grid.shape[-1]
    parts = SceneTensors(
        scenes.grid[index], scenes.pose[index], scenes.low[index], scenes.high[index],
        scenes.grasps[index], scenes.success[index],
        None if scenes.views is None else scenes.views[index],
    )  # fmt: skip
    contexts = torch.empty(u, n**3 + 10)
    grid = contexts[:, : n**3].view(u, n, n, n)
    if k is None:
        grid.copy_(parts.grid)
        pose, low, high, grasps = parts.pose, parts.low, parts.high, parts.grasps
    else:
        k = k.long() % 4
        _turn_grids(parts.grid, k, grid)
        pose, low, high, grasps = _turn_scene_parts(parts, k)
    contexts[:, n**3 :] = torch.cat([pose, low, high], dim=1)
    return SceneTensors(grid, pose, low, high, grasps, parts.success, parts.views), contexts


def scene_negatives(values: Tensor, k: int = 1, generator: torch.Generator | None = None) -> Tensor:
    """``(k, U, M, D)`` negatives from the values ``(U, M, D)`` of a scene's trials (grasps or
    outcomes): trial ``i`` of a scene gets the value of the trial ``k'`` places after it along
    a random cyclic order of that scene's trials, ``k' = 1..k``: a random derangement per
    scene (no trial is its own negative)."""
    u, m, d = values.shape
    if m < k + 1:
        raise ValueError(f"{k} negatives per grasp need at least {k + 1} grasps per scene, got {m}")
    cycle = torch.argsort(torch.rand(u, m, generator=generator), dim=1)  # (U, M) scene order
    position = torch.argsort(cycle, dim=1)  # where grasp i sits in the cycle
    shifts = torch.arange(1, k + 1)[:, None, None]
    partner = torch.gather(cycle.expand(k, u, m), 2, (position[None] + shifts) % m)
    return torch.gather(values.expand(k, u, m, d), 2, partner[..., None].expand(k, u, m, d))
