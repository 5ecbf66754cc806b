r"""The scene context c of the grasp classifier, and the grasp manifold.

A scene enters :mod:`sbi_manifold.inference` as one flat float32 vector that carries the TSDF
:math:`V` and what the prior :math:`p(h \mid V)` needs::

    c = [V.ravel() (N^3), p = f(V) = (x, y, z, yaw) (4), bbox low (3), bbox high (3)]

The hand configuration :math:`h = (x, q)` lives on :math:`\mathbb{R}^3 \times S^3`
(:func:`grasp_manifold`, flat points of 7 numbers).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from sbi_manifold.manifolds import Euclidean, Product, Quaternion
from simulators.grasping.perception.tsdf import TSDFVolume

__all__ = [
    "POSE_DIM",
    "grasp_manifold",
    "context_dim",
    "pack_context",
    "unpack_context",
    "scene_context",
    "tsdf_context",
    "check_grasps",
    "UNIT_TOLERANCE",
]

POSE_DIM = 4  # f(V) = (x, y, z, yaw)
_BOX_DIM = 6  # bbox low (3), high (3)


def grasp_manifold() -> Product:
    """The hand-configuration manifold R^3 x S^3 (points of size 7)."""
    return Product(Euclidean(3), Quaternion())


def context_dim(resolution: int = 40) -> int:
    """Size of a packed scene context: ``resolution**3 + 4 + 6``."""
    return int(resolution) ** 3 + POSE_DIM + _BOX_DIM


def pack_context(tsdf, object_pose, bbox_low, bbox_high) -> Tensor:
    """One scene as a flat float32 context vector.

    Args:
        tsdf: the grid V, shape (N, N, N) (or (B, N, N, N)).
        object_pose: f(V) = (x, y, z, yaw), shape (4,) (or (B, 4)).
        bbox_low, bbox_high: the object voxels' box corners, shape (3,) (or (B, 3)), metres.

    Returns:
        Tensor of shape ``(N^3 + 10,)`` (or ``(B, N^3 + 10)``).
    """
    grid = torch.as_tensor(np.asarray(tsdf, dtype=np.float32))
    if grid.dim() not in (3, 4) or len(set(grid.shape[-3:])) != 1:
        raise ValueError(f"tsdf must have shape (N, N, N) or (B, N, N, N), got {tuple(grid.shape)}")
    batch = grid.shape[:-3]
    parts = [grid.reshape(*batch, -1)]
    for name, value, size in (
        ("object_pose", object_pose, POSE_DIM),
        ("bbox_low", bbox_low, 3),
        ("bbox_high", bbox_high, 3),
    ):
        t = torch.as_tensor(np.asarray(value, dtype=np.float32))
        if tuple(t.shape) != (*batch, size):
            raise ValueError(f"{name} must have shape {(*batch, size)}, got {tuple(t.shape)}")
        parts.append(t)
    return torch.cat(parts, dim=-1)


def unpack_context(context: Tensor, resolution: int = 40) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Inverse of :func:`pack_context` for a batch ``(*B, N^3 + 10)``.

    Returns:
        ``(grid (*B, N, N, N), pose (*B, 4), low (*B, 3), high (*B, 3))``.
    """
    n = int(resolution)
    if context.shape[-1] != context_dim(n):
        raise ValueError(
            f"context must have last dimension {context_dim(n)} (a {n}^3 TSDF, "
            f"pose and box), got shape {tuple(context.shape)}"
        )
    grid, pose, low, high = context.split([n**3, POSE_DIM, 3, 3], dim=-1)
    return grid.reshape(*context.shape[:-1], n, n, n), pose, low, high


def scene_context(scene) -> Tensor:
    """The packed context (N^3 + 10,) of a simulator ``Scene``."""
    return pack_context(scene.tsdf, scene.object_pose, scene.bbox[0], scene.bbox[1])


def tsdf_context(volume: TSDFVolume) -> Tensor:
    """The packed context of a TSDF from elsewhere (its object box and pose read from it).

    Raises:
        ValueError: the TSDF shows no object.
    """
    low, high = volume.object_bbox()
    return pack_context(volume.grid, volume.object_pose(), low, high)


#: A quaternion counts as unit when | |q| - 1 | is at most this.
UNIT_TOLERANCE = 1e-4


def check_grasps(h) -> np.ndarray:
    """Validate grasps h = (x, y, z, qw, qx, qy, qz) and return them as a new float64 (N, 7)
    array with unit quaternions; ``h`` itself is never modified.

    The copy matters: normalising the caller's array in place would change its quaternion in
    the last bits at every call (q / |q| is not idempotent in floating point), and the physics
    of a grasp trial magnifies such a change into another outcome.

    Args:
        h: array-like or tensor, shape (7,) or (N, 7).

    Raises:
        ValueError: wrong shape, a NaN or infinite entry, or a quaternion whose norm differs
            from 1 by more than ``UNIT_TOLERANCE``.
    """
    if isinstance(h, torch.Tensor):
        h = h.detach().cpu().numpy()
    arr = np.array(h, dtype=np.float64)  # a copy (see the docstring)
    if arr.ndim == 1:
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] != 7:
        raise ValueError(
            f"h must have shape (7,) or (N, 7) (x, y, z, qw, qx, qy, qz), got {np.shape(h)}"
        )
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        raise ValueError(f"h contains NaN or infinite values (rows {np.flatnonzero(bad)[:5]})")
    norms = np.linalg.norm(arr[:, 3:], axis=1)
    off = np.abs(norms - 1.0) > UNIT_TOLERANCE
    if off.any():
        i = int(np.flatnonzero(off)[0])
        raise ValueError(
            f"the quaternion h[{i}, 3:7] = {arr[i, 3:].tolist()} is not unit norm "
            f"(|q| = {norms[i]:.6f}); normalise it"
        )
    arr[:, 3:] /= norms[:, None]
    return arr
