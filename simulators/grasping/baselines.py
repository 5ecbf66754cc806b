r"""A grasp planned without learning: the geometric baseline the learned planners are compared
with (``sbi-grasp evaluate``'s ``geometric``)."""

from __future__ import annotations

import math

import numpy as np

from simulators.grasping.hand.model import top_down_quaternion
from simulators.grasping.perception.tsdf import TSDFVolume

__all__ = ["geometric_grasp"]


def geometric_grasp(volume: TSDFVolume, depth: float = 0.03, clearance: float = 0.01) -> np.ndarray:
    """The baseline a practitioner tries first: a top-down grasp at the object points' centroid.

    The TCP (the open fingertips) goes to ``(c_x, c_y, max(z_top - depth, table + clearance))``
    with ``c`` the centroid of the object points and ``z_top`` their highest z; the fingers
    close along the horizontal direction perpendicular to the points' principal axis (yaw
    ``gamma`` of ``object_pose``), i.e. ``q = top_down_quaternion(gamma + pi / 2)``.

    Returns:
        h (7,) float64.
    """
    points = volume.object_points()
    if len(points) < 3:
        raise ValueError("the TSDF holds no object: no geometric grasp")
    pose = volume.object_pose()
    z = max(float(points[:, 2].max()) - depth, volume.table_height + clearance)
    q = top_down_quaternion(float(pose[3]) + math.pi / 2)
    return np.array([float(pose[0]), float(pose[1]), z, *q], dtype=np.float64)
