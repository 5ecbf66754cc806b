r"""One grasp trial with a floating hand, as in VGN and the paper: the hand goes to h, closes,
lifts the object and holds it.

Given a grasp h = (x, q) (TCP position x in S and unit quaternion q = (w, x, y, z)), with
approach axis a = R(q) e_z (``model.APPROACH_AXIS``):

1. **Pre-grasp.** The open hand is placed at (x - d a, q), d = ``pregrasp_distance``. If it
   overlaps the table or the object there, or its palm is under the table top: ``"collision"``.
2. **Approach.** The open hand moves straight to h. Any contact with the table or the object
   before h is reached, or penetration at h, is a ``"collision"`` (VGN counts contact during
   the approach as a failure). The move is kinematic and exact for a rigid translation: at
   each pose the closest distance g from the hand to the table and the object is queried, and
   the hand advances by g - ``contact_tolerance`` (no point of a translated body moves further
   than the translation, so nothing is touched in between), until x is reached or g falls
   below the tolerance. So the TCP reaches x with orientation q, or the trial is a collision:
   pushing a grasp deeper along a runs its palm or fingers into the object, pulling it back
   leaves the fingers closing on air.
3. **Close.** The fingers close at h (``controller.HandController``) with the final torque tau
   of the latent variables, at ``controller.close_speed`` (0.6 rad/s on joint_1: about 90 mm/s
   at the fingertips, inside the real hand's 22-110 mm/s). Fingers collide with the palm and
   with each other. If no phalanx touches the object afterwards: ``"no_contact"``. When a
   kinematic replay of the closing brings no phalanx within ``closing_margin`` of the object and
   no finger onto the table, the trial is a ``"no_contact"`` without stepping.
4. **Lift and hold.** The hand rises by ``lift_height`` (0.10 m) along +z of S and holds for
   ``hold_time`` (1 s). The grasp is a ``"success"`` when, at the end of the hold, the object
   (i) has risen by at least ``lift_height - max_slip``, (ii) has moved by less than
   ``max_slip`` (2 cm) relative to the hand during the hold, and (iii) is pressed by at
   least ``min_fingers`` fingers (2) with a normal force of at least ``min_normal_force`` each.
   Otherwise it is ``"slipped"``: a grasp that holds for a fraction of a second and then falls,
   slides or rests on a single finger is not a success.

At 240 Hz a successful trial takes about 600 steps (close 100-300, lift 120, hold 240), a
"collision" or a kinematic "no_contact" none. Between trials the state saved right after the
world was built (hand parked) is restored with ``pybullet.restoreState``, so the world is
never rebuilt.

Independence of trials. ``restoreState`` restores poses, velocities and joint states, but not
Bullet's collision caches: the per-part contact manifolds of a non-convex object (a compound
of convex parts) survive it, those left by the previous trial change the contact solution of
the next, and an identical grasp could then succeed after one trial and slip after another.
So, before every restore, the object and the hand are first moved apart (``_OBJECT_PARK``,
``_PARK``) and one collision-detection pass (``pybullet.performCollisionDetection``) frees
those manifolds; the state is restored after that. The motor targets and forces of all finger
joints, the constraint's pose and force and the controller's state are set again at every
placement of the hand. A trial is then a function of (h, tau, world) alone: the same grasp
gives the same outcome and, bit for bit, the same final object pose, whatever ran before in
this client or in a fresh one.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pybullet as pb

from sbi_manifold.rotations import quaternion_to_matrix
from simulators.grasping.hand.controller import HandController
from simulators.grasping.hand.model import (
    JOINT_LIMITS,
    HandGeometry,
    write_hand_urdf,
    wxyz_to_xyzw,
)
from simulators.grasping.hand.protocol import HAND_REASONS, REASONS, Outcome, TrialConfig

__all__ = ["REASONS", "HAND_REASONS", "Outcome", "TrialConfig", "GraspTrial", "tcp_pose_matrix"]

_PARK = (0.0, 0.0, 5.0)  # far above the scene: the hand waits here between trials
_OBJECT_PARK = (0.0, 0.0, -5.0)  # far below the table: the object, while caches are cleared


def tcp_pose_matrix(position, quaternion) -> np.ndarray:
    """Homogeneous (4, 4) transform of the TCP frame in S from h's position and (w, x, y, z)."""
    T = np.eye(4)
    T[:3, :3] = quaternion_to_matrix(quaternion)
    T[:3, 3] = np.asarray(position, dtype=float)
    return T


class GraspTrial:
    """Runs trials of one hand against one table and one object in a pybullet client.

    The hand is loaded once; ``set_world`` attaches a table and an object (a new scene) and
    saves the simulation state with the hand parked out of the scene. Every ``run`` restores
    that state (``pybullet.restoreState``, a few microseconds) before placing the hand, so
    consecutive trials share one world and do not depend on each other.

    Args:
        client: pybullet client id (DIRECT).
        table: body id of the table, or None to attach a world later.
        obj: body id of the object (its current pose is its resting pose), or None.
        config: trial parameters.
        geometry: hand dimensions.
    """

    def __init__(
        self,
        client: int,
        table: int | None = None,
        obj: int | None = None,
        config: TrialConfig | None = None,
        geometry: HandGeometry | None = None,
    ) -> None:
        self.client = client
        self.config = config or TrialConfig()
        self.geometry = geometry or HandGeometry()
        c = client
        pb.setPhysicsEngineParameter(
            fixedTimeStep=self.config.time_step,
            numSolverIterations=self.config.solver_iterations,
            deterministicOverlappingPairs=1,
            physicsClientId=c,
        )
        self.hand = pb.loadURDF(
            write_hand_urdf(self.geometry),
            _PARK,
            # Finger-palm and finger-finger contacts are real: a finger that closes on nothing
            # stops at the palm or at another finger (parent-child pairs touch by design).
            flags=pb.URDF_USE_INERTIA_FROM_FILE
            | pb.URDF_USE_SELF_COLLISION
            | pb.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT,
            physicsClientId=c,
        )
        for link in range(-1, pb.getNumJoints(self.hand, physicsClientId=c)):
            # Friction anchors stop the slow creep of held objects that the iterative solver
            # leaves at 30 iterations (measured: as many successes as 100 iterations without).
            pb.changeDynamics(
                self.hand,
                link,
                lateralFriction=self.geometry.finger_friction,
                frictionAnchor=1,
                physicsClientId=c,
            )
        self.tcp_offset = self.geometry.tcp_offset
        self.controller = HandController(c, self.hand, self.config.controller)
        self._finger_of_link = {
            link: finger
            for finger, joints in self.controller.finger_joints.items()
            for link in (joints[0] - 1, *joints)  # link_0 (before joint_1), link_1..link_3
        }
        self.constraint = pb.createConstraint(
            self.hand,
            -1,
            -1,
            -1,
            pb.JOINT_FIXED,
            (0, 0, 0),
            tuple(self.tcp_offset),
            _PARK,
            physicsClientId=c,
        )
        pb.changeConstraint(
            self.constraint, _PARK, maxForce=self.config.constraint_force, physicsClientId=c
        )
        self.table: int | None = None
        self.obj: int | None = None
        self._state: int | None = None
        if table is not None and obj is not None:
            self.set_world(table, obj)

    # --------------------------------------------------------------- world state
    def set_world(self, table: int, obj: int) -> None:
        """Attach a table and an object; the object's current pose becomes its resting pose."""
        c = self.client
        if self._state is not None:
            pb.removeState(self._state, physicsClientId=c)
        self.table, self.obj = int(table), int(obj)
        pose = pb.getBasePositionAndOrientation(self.obj, physicsClientId=c)
        velocity = pb.getBaseVelocity(self.obj, physicsClientId=c)
        self._clear_contacts()
        pb.resetBasePositionAndOrientation(self.obj, *pose, physicsClientId=c)
        pb.resetBaseVelocity(self.obj, *velocity, physicsClientId=c)
        self.park()
        self._state = pb.saveState(physicsClientId=c)

    def reset(self) -> None:
        """Restore the saved state: object at rest, hand parked, no contact history (no
        stepping)."""
        if self._state is None:
            raise RuntimeError("GraspTrial: call set_world(table, obj) before running trials")
        self._clear_contacts()
        pb.restoreState(self._state, physicsClientId=self.client)

    def _clear_contacts(self) -> None:
        """Free Bullet's contact manifolds of the hand, table and object (module docstring).

        With the object far below the table and the hand far above, one collision-detection
        pass drops every contact point and frees the per-part manifolds of compound objects,
        which ``restoreState`` would leave in place (about 3 us). Poses are left where it
        moved them: the caller restores or sets them.
        """
        c = self.client
        pb.resetBasePositionAndOrientation(self.obj, _OBJECT_PARK, (0, 0, 0, 1), physicsClientId=c)
        pb.resetBasePositionAndOrientation(self.hand, _PARK, (0, 0, 0, 1), physicsClientId=c)
        self.controller.reset_open()  # fingers off the palm: frees the hand's own manifolds
        pb.performCollisionDetection(physicsClientId=c)

    def park(self) -> None:
        """Move the hand, open, out of the scene."""
        self._place_hand(np.asarray(_PARK), np.array([1.0, 0.0, 0.0, 0.0]))

    def _place_hand(self, tcp: np.ndarray, q: np.ndarray) -> None:
        c = self.client
        R = quaternion_to_matrix(q)
        orn = wxyz_to_xyzw(q)
        base = tcp - R @ self.tcp_offset
        pb.resetBasePositionAndOrientation(self.hand, tuple(base), orn, physicsClientId=c)
        pb.resetBaseVelocity(self.hand, (0, 0, 0), (0, 0, 0), physicsClientId=c)
        self.controller.reset_open()
        pb.changeConstraint(
            self.constraint,
            tuple(tcp),
            orn,
            maxForce=self.config.constraint_force,
            physicsClientId=c,
        )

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

        Teleports all fingers along the sequence the controller follows in free space (joint_1
        from open to closed, then joint_2, then joint_3) in ``closing_increments`` and queries
        the object within ``closing_margin``. False only when no phalanx comes near the object
        and no finger meets the table on the way (which would stall it and change its path):
        the object, at rest and untouched, then cannot be touched by the physical closing
        either, and the trial is a "no_contact" without physics. The hand is left open.
        """
        cfg = self.config
        c = self.client
        ctrl = self.controller
        if ctrl.config.mode == "scissor":
            return True
        joints = ctrl.finger_joints.values()
        start = ctrl.open_angles()
        ends = {
            1: JOINT_LIMITS["joint_1"][1],
            2: JOINT_LIMITS["joint_2"][1],
            3: JOINT_LIMITS["joint_3"][0],
        }
        try:
            for k, n in zip((1, 2, 3), cfg.closing_increments, strict=True):
                lo = start[next(iter(joints))[k - 1]]
                for angle in np.linspace(lo, ends[k], n + 1)[1:]:
                    for js in joints:
                        pb.resetJointState(self.hand, js[k - 1], angle, physicsClientId=c)
                    if pb.getClosestPoints(
                        self.hand, self.obj, cfg.closing_margin, physicsClientId=c
                    ):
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

    def _object_in_hand(self) -> np.ndarray:
        """The object's position in the TCP frame (3,)."""
        c = self.client
        obj = np.asarray(pb.getBasePositionAndOrientation(self.obj, physicsClientId=c)[0])
        pos, orn = pb.getBasePositionAndOrientation(self.hand, physicsClientId=c)
        rot = np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
        return rot.T @ (obj - np.asarray(pos))

    def finger_forces(self) -> dict[str, float]:
        """Total normal force (N) of each finger on the object (fingers without contact absent)."""
        forces: dict[str, float] = {}
        for ct in pb.getContactPoints(bodyA=self.hand, bodyB=self.obj, physicsClientId=self.client):
            finger = self._finger_of_link.get(ct[3])
            if finger is not None:
                forces[finger] = forces.get(finger, 0.0) + ct[9]
        return forces

    def _touching(self) -> tuple[set[int], set[int]]:
        """(hand links touching anything, hand links touching the object)."""
        contacts = pb.getContactPoints(bodyA=self.hand, physicsClientId=self.client)
        return {ct[3] for ct in contacts}, {ct[3] for ct in contacts if ct[2] == self.obj}

    def _close(self, tau: float) -> int:
        """Close the fingers at the current pose; returns the physics steps taken."""
        cfg = self.config
        c = self.client
        self.controller.start_closing(tau)
        settle = steps = 0
        for i in range(cfg.close_steps):
            pb.stepSimulation(physicsClientId=c)
            steps += 1
            if (i + 1) % cfg.check_every == 0:
                _, on_object = self._touching()
                self.controller.update(on_object, cfg.check_every)
                if self.controller.missed:
                    break
                if self.controller.done:
                    settle += cfg.check_every
                    if settle >= cfg.settle_steps:
                        break
        return steps

    def _lift_and_hold(self, x: np.ndarray, orn) -> tuple[int, bool]:
        """Lift by ``lift_height`` and hold for ``hold_time``; (steps, held by the success
        criteria of the module docstring)."""
        cfg = self.config
        c = self.client
        z0 = pb.getBasePositionAndOrientation(self.obj, physicsClientId=c)[0][2]
        in_hand = None
        n_lift = max(1, int(np.ceil(cfg.lift_height / (cfg.lift_speed * cfg.time_step))))
        steps = 0
        for i in range(1, n_lift + cfg.hold_steps + 1):
            if i <= n_lift:
                target = x + (i / n_lift) * cfg.lift_height * np.array([0.0, 0.0, 1.0])
                pb.changeConstraint(
                    self.constraint,
                    tuple(target),
                    orn,
                    maxForce=cfg.constraint_force,
                    physicsClientId=c,
                )
            pb.stepSimulation(physicsClientId=c)
            steps += 1
            if i == n_lift:
                in_hand = self._object_in_hand()  # the hold starts: the grasp has settled
            if i % 24 == 0 and not self._touching()[1]:
                return steps, False  # dropped: nothing more to wait for
        z1 = pb.getBasePositionAndOrientation(self.obj, physicsClientId=c)[0][2]
        slip = float(np.linalg.norm(self._object_in_hand() - in_hand))
        pressing = [f for f, n in self.finger_forces().items() if n >= cfg.min_normal_force]
        held = (
            z1 - z0 >= cfg.lift_height - cfg.max_slip
            and slip < cfg.max_slip
            and len(pressing) >= cfg.min_fingers
        )
        return steps, held

    # -------------------------------------------------------------------- trial
    def run(
        self,
        position,
        quaternion,
        tau: float,
        park: bool = True,
        observe: Callable[[str], None] | None = None,
    ) -> Outcome:
        """Run one trial of grasp h = (position, quaternion) with final finger torque ``tau``.

        Args:
            position: TCP position in S, shape (3,), metres.
            quaternion: TCP orientation (w, x, y, z), shape (4,), unit norm.
            tau: the latent final torque (35 to 40 in the paper).
            park: move the hand out of the scene afterwards; False leaves hand and object where
                the trial ended (for pictures).
            observe: called with ``"grasp"`` once the fingers have closed (before the lift),
                e.g. to take a picture.

        Returns:
            the ``Outcome``.
        """
        cfg = self.config
        x = np.asarray(position, dtype=float)
        q = np.asarray(quaternion, dtype=float)
        a = quaternion_to_matrix(q)[:, 2]
        orn = wxyz_to_xyzw(q)
        self.reset()
        outcome = None
        start = x - cfg.pregrasp_distance * a
        self._place_hand(start, q)
        if self._below_table(start, q) or self._below_table(x, q) or not self.approach(x, q):
            outcome = Outcome(False, "collision", 0)
        elif cfg.closing_check and not self._closing_may_touch():
            outcome = Outcome(False, "no_contact", 0)
        else:
            steps = self._close(tau)
            if not self._touching()[1]:
                outcome = Outcome(False, "no_contact", steps)
            else:
                if observe is not None:
                    observe("grasp")
                lift_steps, held = self._lift_and_hold(x, orn)
                reason = "success" if held else "slipped"
                outcome = Outcome(held, reason, steps + lift_steps)
        if park:
            self.park()
        return outcome
