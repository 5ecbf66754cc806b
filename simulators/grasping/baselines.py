r"""A grasp planned without learning: the geometric baseline the learned planners are compared
with (``sbi-grasp evaluate``'s ``geometric``)."""

from __future__ import annotations

import math

import numpy as np

from simulators.grasping.hand.base import Hand
from simulators.grasping.hand.frames import top_down_quaternion
from simulators.grasping.hand.hands import as_hand
from simulators.grasping.perception.tsdf import TSDFVolume

__all__ = ["geometric_grasp"]


def geometric_grasp(
    volume: TSDFVolume,
    depth: float = 0.03,
    clearance: float = 0.01,
    hand: Hand | str | None = None,
) -> np.ndarray:
    """The baseline a practitioner tries first: a top-down grasp at the object points' centroid,
    closing across the object's shortest horizontal axis (VGN's and GIGA's for two jaws).

    The TCP goes to ``(c_x, c_y, max(z_top - depth, table + clearance + t))`` with ``c`` the
    centroid of the object points, ``z_top`` their highest z and ``t = hand.tip_reach`` (how
    far the hand reaches beyond the TCP: 0 for the Robotiq 3F, whose TCP is at the tips of its
    open hand); the hand closes along the horizontal direction perpendicular to the points'
    principal axis (yaw ``gamma`` of ``object_pose``), i.e.
    ``q = top_down_quaternion(gamma + pi / 2)``.

    Args:
        volume: the TSDF.
        depth: how far below the object's top the TCP goes (m).
        clearance: the least height of the hand's tips above the table (m).
        hand: the hand (default the Robotiq 3F).

    Returns:
        h (7,) float64.
    """
    points = volume.object_points()
    if len(points) < 3:
        raise ValueError("the TSDF holds no object: no geometric grasp")
    pose = volume.object_pose()
    floor = volume.table_height + clearance + as_hand(hand).tip_reach
    z = max(float(points[:, 2].max()) - depth, floor)
    q = top_down_quaternion(float(pose[3]) + math.pi / 2)
    return np.array([float(pose[0]), float(pose[1]), z, *q], dtype=np.float64)
