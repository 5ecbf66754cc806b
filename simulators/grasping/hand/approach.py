"""The trial's checks without physics: the pre-grasp, the approach and the closing check.

Steps 1 and 2 of a trial (``trial`` module docstring) and the kinematic closing check of step 3
move the hand by teleporting it and query Bullet's closest points; nothing is stepped, so a
trial decided here costs well under a millisecond. ``KinematicChecks`` is mixed into
``trial.GraspTrial``, which provides the client, the bodies, the controller and the hand's
placement (``_place_hand``).
"""

from __future__ import annotations

import numpy as np
import pybullet as pb

from sbi_manifold.rotations import quaternion_to_matrix

__all__ = ["KinematicChecks"]


class KinematicChecks:
    """Collision, approach and closing checks of a ``GraspTrial`` (no stepping).

    Uses the trial's ``client``, ``hand``, ``table``, ``obj``, ``config``, ``controller``,
    ``tcp_offset`` and ``_place_hand(tcp, q)``.
    """

    def _below_table(self, tcp: np.ndarray, q: np.ndarray) -> bool:
        """Is the palm centre under the table top? The table is a solid block, so a hand there
        would have come through it (its thin box alone would not tell)."""
        return float((tcp - quaternion_to_matrix(q) @ self.tcp_offset)[2]) < self.config.table_top

    def in_collision(self) -> bool:
        """Does the hand, where it is now, overlap the table or the object? (No stepping.)"""
        c = self.client
        for other in (self.table, self.obj):
            if pb.getClosestPoints(self.hand, other, 0.0, physicsClientId=c):
                return True
        return False

    def _closing_may_touch(self) -> bool:
        """Kinematic closing check (no stepping): may the closing fingers touch the object?

        Teleports the fingers along the poses of the closing in free space
        (``controller.closing_poses(closing_increments)``, e.g. the Robotiq's joint_1 from
        open to closed, then joint_2, then joint_3) and queries the object within
        ``closing_margin``. False only when no finger link comes near the object and no finger
        meets the table on the way (which would stall it and change its path): the object, at
        rest and untouched, then cannot be touched by the physical closing either, and the
        trial is a "no_contact" without physics. The hand is left open.
        """
        cfg = self.config
        c = self.client
        ctrl = self.controller
        poses = ctrl.closing_poses(cfg.closing_increments)
        if poses is None:
            return True
        try:
            for pose in poses:
                for joint, value in pose:
                    pb.resetJointState(self.hand, joint, value, physicsClientId=c)
                if pb.getClosestPoints(self.hand, self.obj, cfg.closing_margin, physicsClientId=c):
                    return True
                if pb.getClosestPoints(
                    self.hand, self.table, cfg.contact_tolerance, physicsClientId=c
                ):
                    return True
            return False
        finally:
            ctrl.reset_open()

    def _gap(self, limit: float) -> float:
        """Smallest distance from the hand to the table or the object, capped at ``limit``."""
        c = self.client
        gap = limit
        for other in (self.table, self.obj):
            for pt in pb.getClosestPoints(self.hand, other, limit, physicsClientId=c):
                gap = min(gap, pt[8])
        return gap

    def approach(self, x: np.ndarray, q: np.ndarray) -> bool:
        """Move the open hand from the pre-grasp pose straight to h; True if it got there
        without touching the table or the object (module docstring, step 2). The hand is left
        at the last pose reached."""
        cfg = self.config
        a = quaternion_to_matrix(q)[:, 2]
        travelled = 0.0
        while True:
            tcp = x - (cfg.pregrasp_distance - travelled) * a
            self._place_hand(tcp, q)
            remaining = cfg.pregrasp_distance - travelled
            gap = self._gap(remaining + cfg.contact_tolerance)
            if gap < cfg.contact_tolerance:
                return False
            if remaining <= 0.0:
                return True
            travelled = min(cfg.pregrasp_distance, travelled + gap - 0.5 * cfg.contact_tolerance)
