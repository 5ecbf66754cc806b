r"""The TSDF seen from the hand: the values of V at a lattice of points fixed in the grasp frame.

A classifier that sees V only through one global embedding has to learn where the object's
surface lies relative to every grasp from a vector of 128 numbers; a grasp's outcome depends
on the few centimetres the hand closes on. The hand view gives the head that geometry
directly: for a grasp :math:`h = (x, q)` and the :math:`Q` points :math:`p_k` of a lattice in
the TCP frame (``hand.frames``: z the approach, x the closing axis), V is read at the
world points

.. math:: w_k = x + R(q)\, p_k, \qquad f_k(h) = \tilde V(w_k), \quad k = 1 \dots Q,

with :math:`\tilde V` the trilinear interpolation of the voxel values between voxel centres
(grid convention of :mod:`simulators.grasping.perception.tsdf`: ``grid[i, j, k]`` at
``origin + (i + 1/2, j + 1/2, k + 1/2) l / N``), and 1 (free space, the TSDF's value for
unobserved space) outside the cube. :math:`f` is differentiable in :math:`h` almost
everywhere: its gradient is the interpolated TSDF's slope (a surface normal near the surface)
carried through :math:`R(q)`, which is what the MAP's ascent follows.

The lattice spans the hand's grasp region, and each hand has its own (``Hand.lattice``: points
per axis and the box they span in E); the network reads the lattice of the hand it was trained
for (``GraspNetworkConfig.hand``).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from sbi_manifold.rotations import quadratic_form, quaternion_to_matrix
from simulators.grasping.perception.tsdf import WORKSPACE_ORIGIN, WORKSPACE_SIZE

__all__ = [
    "lattice_points",
    "sample_volumes",
    "read_unit",
    "lattice_map",
    "lattice_unit",
    "hand_view",
]


def lattice_points(shape: Sequence[int], low: Sequence[float], high: Sequence[float]) -> Tensor:
    """The ``prod(shape)`` points of a regular lattice from ``low`` to ``high`` (corners
    included), shape ``(Q, 3)``, ordered with the last axis fastest."""
    if len(shape) != 3 or len(low) != 3 or len(high) != 3 or min(shape) < 1:
        raise ValueError(
            f"a lattice needs 3 sizes >= 1 and two 3-vectors, got {shape}, {low}, {high}"
        )
    axes = [
        torch.linspace(lo, hi, n) if n > 1 else torch.tensor([(lo + hi) / 2])
        for n, lo, hi in zip(shape, low, high, strict=True)
    ]
    return torch.stack(torch.meshgrid(*axes, indexing="ij"), dim=-1).reshape(-1, 3)


def sample_volumes(
    volumes: Tensor, index: Tensor, points: Tensor, size: float, origin: Sequence[float]
) -> Tensor:
    r"""Trilinear interpolation of voxel grids at world points, 1 outside the cube.

    Args:
        volumes: (U, N, N, N) grids over the cube ``[origin, origin + size]``, indexed
            [x, y, z].
        index: (R,) int64, the volume each row reads.
        points: (R, P, 3) world points.

    Returns:
        (R, P) values; differentiable in ``points``.
    """
    return read_unit(volumes - 1.0, index, _to_unit(points, size, origin))


def _to_unit(points: Tensor, size: float, origin: Sequence[float]) -> Tensor:
    """World points (*, 3) in grid_sample's coordinates: grid_sample's (x, y, z) index
    (W, H, D) is the grid's (z, y, x); -1 and 1 are the cube's faces (align_corners=False puts
    the voxel centres at origin + (i + 1/2) l / N)."""
    origin_t = torch.as_tensor(origin, dtype=points.dtype, device=points.device)
    return ((points - origin_t) * (2.0 / size) - 1.0).flip(-1)


def _grid_sample(free: Tensor, coords: Tensor) -> Tensor:
    """Trilinear reads of ``free (U, 1, N, N, N)`` at ``coords (U, P, 3)``, 0 outside: (U, P)."""
    read = nn.functional.grid_sample(
        free, coords.reshape(len(free), -1, 1, 1, 3), mode="bilinear", padding_mode="zeros",
        align_corners=False,
    )  # fmt: skip
    return read.reshape(len(free), -1)


def read_unit(free: Tensor, index: Tensor, unit: Tensor) -> Tensor:
    """The values of ``free + 1`` at grid_sample coordinates ``unit (R, P, 3)`` ((z, y, x) in
    [-1, 1] over the cube), 1 outside; ``free (U, N, N, N)`` is the grids minus 1 (0 = free
    space, grid_sample's padding), row ``r`` reads ``free[index[r]]``.

    The rows are grouped by volume and read with one ``grid_sample`` call (volume ``u`` gets a
    block of its rows' points, padded to the largest group): ten times faster on a CPU than
    gathering the eight corners by index. Rows already grouped in order, as many per volume
    (a training batch: M grasps per scene), are that block as they are.
    """
    num, (rows, p) = len(free), unit.shape[:2]
    free = free.to(unit.dtype)[:, None]
    if num == 1:  # one scene (planning): no grouping, and no check of the index
        return _grid_sample(free, unit).reshape(rows, p) + 1.0
    counts = torch.bincount(index, minlength=num)
    if (
        rows % num == 0
        and bool((counts == rows // num).all())
        and bool((index[1:] >= index[:-1]).all())
    ):
        return _grid_sample(free, unit).reshape(rows, p) + 1.0
    order = torch.argsort(index, stable=True)
    starts = torch.cumsum(counts, 0) - counts
    slot = torch.arange(rows, device=unit.device) - starts[index[order]]
    block = torch.full((num, int(counts.max()), p, 3), 2.0, dtype=unit.dtype, device=unit.device)
    block = block.index_put((index[order], slot), unit[order])
    read = _grid_sample(free, block)
    values = read.reshape(num, -1, p)[index[order], slot] + 1.0
    return torch.empty_like(values).index_copy(0, order, values)


def lattice_map(lattice: Tensor, size: float = WORKSPACE_SIZE) -> Tensor:
    r"""The constant matrix :math:`G` (16, 3 Q) that carries :math:`\operatorname{vec}(q q^\top)`
    to the lattice's offsets in grid_sample's coordinates (:func:`lattice_unit`).

    :math:`R(q)` is a quadratic form in q, :math:`R(q) = \sum_{cd} q_c q_d S_{cd}` with
    :math:`S_{cd} = (R(e_c + e_d) - R(e_c) - R(e_d)) / 2` (polarisation of
    ``rotations.quaternion_to_matrix``), so the offset of point k along grid axis i, with
    :math:`s = 2 / l` and :math:`F` the axis reversal (x, y, z) -> (z, y, x), is
    :math:`s (F R(q) p_k)_i = \sum_{cd} q_c q_d\, s (F S_{cd} p_k)_i`.
    """
    forms = quadratic_form(quaternion_to_matrix)  # S_cd (4, 4, 3, 3)
    offsets = (2.0 / size) * torch.einsum("cdij,kj->cdki", forms.flip(-2), lattice.double())
    return offsets.reshape(16, 3 * len(lattice)).to(lattice.dtype)


def lattice_unit(
    theta: Tensor,
    grasp_map: Tensor,
    size: float = WORKSPACE_SIZE,
    origin: Sequence[float] = WORKSPACE_ORIGIN,
) -> Tensor:
    r"""The world points :math:`w_k = x + R(q) p_k` of the lattice for grasps ``theta (R, 7)``,
    in grid_sample's coordinates (:func:`read_unit`), shape ``(R, Q, 3)``:
    :math:`F(s (x - o) - 1) + \operatorname{vec}(q q^\top) G` with ``grasp_map`` =
    :math:`G` = :func:`lattice_map` of the lattice. A handful of tensor operations whatever the
    number of grasps: the MAP's single grasp costs no more than a rotation, a training batch's
    thousands one product.
    """
    centre = _to_unit(theta[:, :3], size, origin)  # (R, 3)
    q = theta[:, 3:]
    offsets = (q[:, :, None] * q[:, None, :]).reshape(-1, 16) @ grasp_map.to(theta)
    return centre[:, None, :] + offsets.reshape(len(theta), -1, 3)


def hand_view(
    volumes: Tensor,
    index: Tensor,
    theta: Tensor,
    lattice: Tensor,
    size: float = WORKSPACE_SIZE,
    origin: Sequence[float] = WORKSPACE_ORIGIN,
) -> Tensor:
    r"""The hand view :math:`f(h)` (module docstring) of grasps on their scenes' volumes.

    Args:
        volumes: (U, N, N, N) TSDF grids.
        index: (R,) int64, the volume of each grasp.
        theta: (R, 7) grasps ``(x, q)``, q a unit quaternion (w, x, y, z).
        lattice: (Q, 3) points in the TCP frame (:func:`lattice_points`).

    Returns:
        (R, Q) TSDF values; differentiable in ``theta`` (the gradient in q is exact along the
        sphere's tangent space, which is what the Riemannian ascent uses).
    """
    unit = lattice_unit(theta, lattice_map(lattice, size), size, origin)
    return read_unit(volumes - 1.0, index, unit)
