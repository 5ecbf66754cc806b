r"""Does the open hand clear what V shows? A swept-box test, batched over grasps.

The open hand is a union of K oriented boxes (its collision shapes, read from the hand's URDF in
its open pose, ``Hand.open_joint_angles``), fixed in the TCP frame E. A grasp
h = (x, q) with rotation R = R(q) and approach axis a = R e_z is *clear* when the open hand,
moved from the pre-grasp pose (x - d a, q) straight to h, never meets

1. the table plane z = z_t: every box corner c (in E) stays above it, i.e. for the lowest
   point of the sweep, ``x_z + min_c (R c)_z + min(0, -d a_z) >= z_t + margin``; and
2. the observed surface: no point p of the TSDF's object points lies in the swept hand. In E
   the sweep moves the hand by -s e_z, s in [0, d], so p (at p_E = R^T (p - x)) is hit iff
   p_E + s e_z lies in a box for some s: the swept hand is a fixed set in E, precomputed once
   as an occupancy grid of 2.5 mm cells (the boxes inflated by ``margin``, then an OR along
   e_z over d), and each point is one look-up.

Only V enters (the table plane is the workspace's lower face and the points come from the
TSDF), never the true scene: this is what a real robot can check before it moves. Points are
taken from the TSDF's surface (one every voxel, 7.5 mm at 40^3 over 0.30 m), so ``margin``
should be about half a voxel for the test to be conservative between points.

Cost: the table test is O(N K) and is run first; the surface test is O(N' P) look-ups on the N'
grasps that pass it, with P points (a few hundred).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import pybullet as pb
import torch
from torch import Tensor

from sbi_manifold.rotations import quaternion_to_matrix
from simulators.grasping.hand.base import Hand

__all__ = ["HandBoxes", "open_hand_boxes", "clear_of_table", "clear_of_points", "is_clear"]


@dataclass(frozen=True, eq=False)
class HandBoxes:
    """K oriented boxes in the TCP frame: ``centres (K, 3)``, ``axes (K, 3, 3)`` (columns are
    the box axes in E), ``half (K, 3)`` half-sides, metres."""

    centres: np.ndarray
    axes: np.ndarray
    half: np.ndarray

    def corners(self) -> np.ndarray:
        """The 8 K box corners in E, shape (8 K, 3)."""
        signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
        local = signs[None] * self.half[:, None, :]  # (K, 8, 3)
        return (self.centres[:, None, :] + local @ self.axes.transpose(0, 2, 1)).reshape(-1, 3)


@functools.lru_cache(maxsize=8)
def open_hand_boxes(hand: Hand) -> HandBoxes:
    """The collision boxes of the open hand in the TCP frame, read from its URDF in pybullet.

    Args:
        hand: the hand; its joints are set to ``hand.open_joint_angles()``.
    """
    client = pb.connect(pb.DIRECT)
    try:
        body = pb.loadURDF(hand.urdf_path(), physicsClientId=client)
        opened = hand.open_joint_angles()
        for j in range(pb.getNumJoints(body, physicsClientId=client)):
            name = pb.getJointInfo(body, j, physicsClientId=client)[1].decode()
            if name in opened:
                pb.resetJointState(body, j, opened[name], physicsClientId=client)
        tcp = hand.tcp_offset
        centres, axes, half = [], [], []
        for link in range(-1, pb.getNumJoints(body, physicsClientId=client)):
            # Collision shape frames are given relative to the link's inertial frame.
            if link == -1:
                pos, orn = pb.getBasePositionAndOrientation(body, physicsClientId=client)
            else:
                state = pb.getLinkState(
                    body, link, computeForwardKinematics=1, physicsClientId=client
                )
                pos, orn = state[0], state[1]
            for shape in pb.getCollisionShapeData(body, link, physicsClientId=client):
                if shape[2] != pb.GEOM_BOX:
                    raise ValueError(f"hand link {link} has a collision shape that is not a box")
                wpos, worn = pb.multiplyTransforms(pos, orn, shape[5], shape[6])
                rot = np.array(pb.getMatrixFromQuaternion(worn)).reshape(3, 3)
                centres.append(np.asarray(wpos) - tcp)
                axes.append(rot)
                half.append(np.asarray(shape[3]) / 2.0)
        return HandBoxes(np.array(centres), np.array(axes), np.array(half))
    finally:
        pb.disconnect(physicsClientId=client)


def clear_of_table(
    h: Tensor, boxes: HandBoxes, distance: float, table_top: float = 0.0, margin: float = 0.004
) -> Tensor:
    """Whether the swept open hand stays above the table plane, shape (N,) bool.

    Args:
        h: grasps (N, 7) = (x, q), q unit (w, x, y, z).
        boxes: the open hand (:func:`open_hand_boxes`).
        distance: pre-grasp distance d (m).
        table_top: z_t of the table plane (m).
        margin: clearance required (m).
    """
    h = h.to(torch.float32)
    row_z = quaternion_to_matrix(h[:, 3:])[:, 2, :]  # (N, 3): the world z of each TCP axis
    corners = torch.as_tensor(boxes.corners(), dtype=torch.float32)  # (C, 3)
    lowest = (row_z @ corners.T).amin(dim=-1)  # min_c (R c)_z
    sweep = torch.clamp(-distance * row_z[:, 2], max=0.0)  # -d a_z when the hand backs down
    return h[:, 2] + lowest + sweep >= table_top + margin


@dataclass(frozen=True)
class SweptHand:
    """The open hand swept from the pre-grasp pose to h, as an occupancy grid in E.

    ``occupied[i, j, k]`` is True when the cell of centre ``origin + (i, j, k + 1/2) cell``
    lies within ``margin`` of a box of the hand at some point of the sweep. Built from the
    static occupancy of the inflated boxes, then swept: a point p_E is hit when p_E + s e_z is
    in the hand for some s in [0, d], i.e. an OR over the cells from k to k + d / cell.
    Conservative for ``margin`` at least the cell's half diagonal.
    """

    origin: np.ndarray
    cell: float
    occupied: Tensor


@functools.lru_cache(maxsize=8)
def swept_hand(boxes: HandBoxes, distance: float, margin: float, cell: float = 0.0025) -> SweptHand:
    """The occupancy grid of the swept open hand (see :class:`SweptHand`)."""
    if margin < cell * np.sqrt(3) / 2:
        raise ValueError(f"margin {margin} must be at least the half diagonal of a {cell} m cell")
    corners = boxes.corners()
    low = corners.min(axis=0) - margin - cell
    low[2] -= distance
    high = corners.max(axis=0) + margin + cell
    shape = np.ceil((high - low) / cell).astype(int)
    grids = [low[d] + (np.arange(shape[d]) + 0.5) * cell for d in range(3)]
    centres = np.stack(np.meshgrid(*grids, indexing="ij"), axis=-1).reshape(-1, 3)
    occupied = np.zeros(len(centres), dtype=bool)
    for m, b, e in zip(boxes.centres, boxes.axes, boxes.half, strict=True):
        u = (centres - m) @ b  # box coordinates of every cell centre
        occupied |= (np.abs(u) <= e + margin).all(axis=1)
    occ = torch.as_tensor(occupied.reshape(*shape))
    # Sweep: cell k is hit when any of cells k .. k + n is occupied (a cumulative count).
    n = int(np.ceil(distance / cell))
    count = torch.nn.functional.pad(occ.to(torch.int32).cumsum(dim=2), (1, 0))
    top = torch.clamp(torch.arange(shape[2]) + n + 1, max=shape[2])
    swept = count[:, :, top] - count[:, :, : shape[2]] > 0
    return SweptHand(low, cell, swept)


def clear_of_points(
    h: Tensor,
    points: Tensor,
    boxes: HandBoxes,
    distance: float,
    margin: float = 0.004,
    chunk: int = 1024,
) -> Tensor:
    """Whether no point lies in the open hand swept from the pre-grasp pose to h, (N,) bool.

    The points are taken into E, p_E = R^T (p - x), and looked up in the occupancy grid of the
    swept hand (:func:`swept_hand`, cells of 2.5 mm), which is conservative by ``margin``. The
    grid is read with a free border of one cell: a cell index k = floor((p_E - o) / cell) is
    clamped to [-1, n] and shifted by one, so that every point outside the grid reads the
    border, and the flat index is one small matrix product (exact in float32 below 2^24 cells).

    Args:
        h: grasps (N, 7).
        points: observed surface points (P, 3), metres, workspace frame.
        boxes: the open hand.
        distance: pre-grasp distance d (m).
        margin: every box is inflated by this much (m).
        chunk: grasps processed at once.
    """
    h = h.detach().to(torch.float32)  # (a yes or no: no gradient)
    points = torch.as_tensor(points, dtype=torch.float32)
    if len(points) == 0 or len(h) == 0:
        return torch.ones(len(h), dtype=torch.bool)
    grid = swept_hand(boxes, float(distance), float(margin))
    flat, strides, last = _bordered(boxes, float(distance), float(margin))
    origin = torch.as_tensor(grid.origin, dtype=torch.float32)
    out = torch.empty(len(h), dtype=torch.bool)
    for start in range(0, len(h), chunk):
        hc = h[start : start + chunk]
        rot = quaternion_to_matrix(hc[:, 3:])  # (n, 3, 3)
        local = torch.bmm(points[None].expand(len(hc), -1, -1) - hc[:, None, :3], rot)
        k = torch.floor_((local - origin) / grid.cell).clamp_(min=-1.0)  # (n, P, 3)
        k = torch.minimum(k, last, out=k).add_(1.0)
        hit = flat[(k @ strides).long()]  # (n, P)
        out[start : start + len(hc)] = ~hit.any(dim=1)
    return out


@functools.lru_cache(maxsize=8)
def _bordered(boxes: HandBoxes, distance: float, margin: float) -> tuple[Tensor, Tensor, Tensor]:
    """The swept hand's occupancy with a free border of one cell, flattened; the float32
    strides of its flat index; the grid's shape (n_x, n_y, n_z) as float32."""
    grid = swept_hand(boxes, distance, margin)
    padded = torch.nn.functional.pad(grid.occupied, (1, 1, 1, 1, 1, 1))
    if padded.numel() >= 2**24:
        raise ValueError(f"a swept-hand grid of {padded.numel()} cells is too fine to index")
    n = padded.shape
    strides = torch.tensor([n[1] * n[2], n[2], 1], dtype=torch.float32)
    return padded.reshape(-1), strides, torch.tensor(grid.occupied.shape, dtype=torch.float32)


def is_clear(
    h: Tensor,
    points: Tensor,
    boxes: HandBoxes,
    distance: float,
    table_top: float = 0.0,
    margin: float = 0.004,
) -> Tensor:
    """Table test, then the surface test on the grasps that pass it; (N,) bool."""
    ok = clear_of_table(h, boxes, distance, table_top, margin)
    idx = ok.nonzero().squeeze(-1)
    if len(idx):
        ok[idx] = clear_of_points(h[idx], points, boxes, distance, margin)
    return ok
