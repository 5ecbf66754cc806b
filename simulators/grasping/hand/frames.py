"""The frames every hand shares: the TCP frame E, its approach axis, and quaternion orders.

A grasp h = (x, q) places the TCP frame E of the hand in the world S: x is its origin (m) and
q = (w, x, y, z) its orientation. Every hand is modelled with its approach axis along +z of E
(``APPROACH_AXIS``: from the hand's base into the object) and closes its fingers along x of E;
a hand's URDF base link has E's axes, the TCP at ``Hand.tcp_offset`` in that link's frame.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "APPROACH_AXIS",
    "approach_modes",
    "closing_axes",
    "top_down_quaternion",
    "wxyz_to_xyzw",
    "xyzw_to_wxyz",
]

#: The approach axis in the TCP frame: +z, from the hand's base into the object.
APPROACH_AXIS = np.array([0.0, 0.0, 1.0])


def top_down_quaternion(yaw: float = 0.0) -> np.ndarray:
    """TCP orientation (w, x, y, z) of a top-down grasp: approach axis along -z of S.

    R = R_z(yaw) R_x(pi): the TCP x axis (the closing direction) is (cos yaw, sin yaw, 0) in S.

    Returns:
        unit quaternion, shape (4,), float64.
    """
    return np.array([0.0, np.cos(yaw / 2), np.sin(yaw / 2), 0.0])


def wxyz_to_xyzw(q) -> tuple[float, float, float, float]:
    """(w, x, y, z) -> (x, y, z, w), the order pybullet uses."""
    return (float(q[1]), float(q[2]), float(q[3]), float(q[0]))


def xyzw_to_wxyz(q) -> np.ndarray:
    """(x, y, z, w) from pybullet -> (w, x, y, z), shape (4,)."""
    return np.array([q[3], q[0], q[1], q[2]], dtype=float)


def _to_scipy(q: np.ndarray) -> Rotation:
    return Rotation.from_quat(np.asarray(q)[..., [1, 2, 3, 0]])


def _from_scipy(rot: Rotation) -> np.ndarray:
    return rot.as_quat()[..., [3, 0, 1, 2]]


def approach_modes(spins: int = 4) -> np.ndarray:
    """Five approaches, each at ``spins`` rotations about its own approach axis, as unit
    quaternions (w, x, y, z), shape (5 spins, 4), float64.

    The approaches are one top-down (approach along -z of S, ``top_down_quaternion()``) and
    four from the side (approach horizontal, along +x, +y, -x, -y of S: the top-down one tilted
    by R_z(phi) R_y(-pi/2), phi = k pi/2); approach k at spin j is
    nu = nu_k (x) (cos(j pi/spins), sin(j pi/spins) a), a = ``APPROACH_AXIS``. Row
    ``spins k + j``; signs are fixed so that w >= 0.
    """
    top = _to_scipy(top_down_quaternion())
    mains = [top] + [
        Rotation.from_euler("z", k * math.pi / 2) * Rotation.from_euler("y", -math.pi / 2) * top
        for k in range(4)
    ]
    turns = [Rotation.from_rotvec(APPROACH_AXIS * j * 2 * math.pi / spins) for j in range(spins)]
    modes = np.stack([_from_scipy(main * turn) for main in mains for turn in turns])
    modes[modes[:, 0] < 0] *= -1.0
    return modes


def closing_axes(quaternions: np.ndarray) -> np.ndarray:
    """The closing axis (x of E) in S of each orientation (..., 4) -> (..., 3)."""
    return _to_scipy(quaternions).apply(np.array([1.0, 0.0, 0.0]))
