r"""Does the open hand clear what V shows? A swept-box test, batched over grasps.

The open hand is a union of K oriented boxes (its collision shapes: the palm and the 4 links of
each finger, read from the URDF in the open pose), fixed in the TCP frame E. A grasp
h = (x, q) with rotation R = R(q) and approach axis a = R e_z is *clear* when the open hand,
moved from the pre-grasp pose (x - d a, q) straight to h, never meets

1. the table plane z = z_t: every box corner c (in E) stays above it, i.e. for the lowest
   point of the sweep, ``x_z + min_c (R c)_z + min(0, -d a_z) >= z_t + margin``; and
2. the observed surface: no point p of the TSDF's object points lies in a swept box. In E the
   sweep moves the hand by -s e_z, s in [0, d], so p (at p_E = R^T (p - x)) is hit by box k
   (centre m_k, axes B_k, half-sides e_k, inflated by ``margin``) iff some s in [0, d] has
   |B_k^T (p_E + s e_z - m_k)| <= e_k on all three axes: three slabs, each an interval of s,
   whose intersection with [0, d] is not empty.

Only V enters (the table plane is the workspace's lower face and the points come from the
TSDF), never the true scene: this is what a real robot can check before it moves. Points are
taken from the TSDF's surface (one every voxel, 7.5 mm at 40^3 over 0.30 m), so ``margin``
should be about half a voxel for the test to be conservative between points.

Cost: the table test is O(N K) and is run first; the surface test is O(N' P K) on the N' grasps
that pass it, with P points (about 10^3).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import pybullet as pb
import torch
from torch import Tensor

from simulators.grasping.hand.model import JOINT_LIMITS, HandGeometry, write_hand_urdf

__all__ = ["HandBoxes", "open_hand_boxes", "clear_of_table", "clear_of_points", "is_clear"]


@dataclass(frozen=True)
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
def open_hand_boxes(geometry: HandGeometry | None = None, scissor: float = 0.0) -> HandBoxes:
    """The collision boxes of the open hand in the TCP frame, read from its URDF in pybullet.

    Args:
        geometry: hand dimensions.
        scissor: scissor angle of fingers 1 and 2 (0 in the basic mode).
    """
    g = geometry or HandGeometry()
    client = pb.connect(pb.DIRECT)
    try:
        hand = pb.loadURDF(write_hand_urdf(g), physicsClientId=client)
        open_angle = {"1": JOINT_LIMITS["joint_1"][0], "2": JOINT_LIMITS["joint_2"][0]}
        open_angle["3"] = JOINT_LIMITS["joint_3"][1]
        for j in range(pb.getNumJoints(hand, physicsClientId=client)):
            name = pb.getJointInfo(hand, j, physicsClientId=client)[1].decode()
            if name.startswith("palm_finger_") and name != "palm_finger_middle_joint":
                pb.resetJointState(hand, j, scissor, physicsClientId=client)
            elif "_joint_" in name:
                pb.resetJointState(hand, j, open_angle[name[-1]], physicsClientId=client)
        tcp = g.tcp_offset
        centres, axes, half = [], [], []
        for link in range(-1, pb.getNumJoints(hand, physicsClientId=client)):
            # Collision shape frames are given relative to the link's inertial frame.
            if link == -1:
                pos, orn = pb.getBasePositionAndOrientation(hand, physicsClientId=client)
            else:
                state = pb.getLinkState(
                    hand, link, computeForwardKinematics=1, physicsClientId=client
                )
                pos, orn = state[0], state[1]
            for shape in pb.getCollisionShapeData(hand, link, physicsClientId=client):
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


def _rotations(q: Tensor) -> Tensor:
    """Rotation matrices (N, 3, 3) of unit quaternions (N, 4) in (w, x, y, z) order."""
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(*q.shape[:-1], 3, 3)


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
    h = h.to(torch.float64)
    rot = _rotations(h[:, 3:])
    corners = torch.as_tensor(boxes.corners(), dtype=torch.float64)  # (C, 3)
    lowest = (corners @ rot[:, 2, :].unsqueeze(-1)).squeeze(-1).amin(dim=-1)  # min_c (R c)_z
    approach_z = rot[:, 2, 2]
    sweep = torch.clamp(-distance * approach_z, max=0.0)
    return h[:, 2] + lowest + sweep >= table_top + margin


def clear_of_points(
    h: Tensor,
    points: Tensor,
    boxes: HandBoxes,
    distance: float,
    margin: float = 0.004,
    chunk: int = 256,
) -> Tensor:
    """Whether no point lies in the open hand swept from the pre-grasp pose to h, (N,) bool.

    Args:
        h: grasps (N, 7).
        points: observed surface points (P, 3), metres, workspace frame.
        boxes: the open hand.
        distance: pre-grasp distance d (m).
        margin: every box is inflated by this much (m).
        chunk: grasps processed at once (bounds the memory at chunk x P x K).
    """
    h = h.to(torch.float32)
    points = torch.as_tensor(points, dtype=torch.float32)
    if len(points) == 0 or len(h) == 0:
        return torch.ones(len(h), dtype=torch.bool)
    centres = torch.as_tensor(boxes.centres, dtype=torch.float32)  # (K, 3)
    axes = torch.as_tensor(boxes.axes, dtype=torch.float32)  # (K, 3, 3)
    half = torch.as_tensor(boxes.half, dtype=torch.float32) + margin  # (K, 3)
    # In box coordinates the sweep direction e_z is v_k = B_k^T e_z, the same for every point.
    v = axes[:, 2, :]  # (K, 3): row 2 of B_k = (B_k^T e_z)
    safe_v = torch.where(v.abs() < 1e-9, torch.full_like(v, 1e-9), v)
    out = torch.empty(len(h), dtype=torch.bool)
    for start in range(0, len(h), chunk):
        hc = h[start : start + chunk]
        rot = _rotations(hc[:, 3:])  # (n, 3, 3)
        local = torch.einsum("nji,npj->npi", rot, points[None] - hc[:, None, :3])  # R^T (p - x)
        u = torch.einsum("kji,npkj->npki", axes, local[:, :, None, :] - centres)  # (n, P, K, 3)
        # |u + s v| <= e  <=>  s in [(-e - u) / v, (e - u) / v] (ordered by the sign of v)
        lo = (-half - u) / safe_v
        hi = (half - u) / safe_v
        s_min = torch.minimum(lo, hi).amax(dim=-1).clamp(min=0.0)
        s_max = torch.maximum(lo, hi).amin(dim=-1).clamp(max=distance)
        hit = (s_min <= s_max).any(dim=-1).any(dim=-1)
        out[start : start + chunk] = ~hit
    return out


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
