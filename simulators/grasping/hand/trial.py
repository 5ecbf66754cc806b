"""One grasp trial with a floating hand, as in VGN: pre-grasp check, approach, close, lift, hold.

Given a grasp h = (x, q) (TCP position x in S and unit quaternion q = (w, x, y, z)), with
approach axis a = R(q) e_z (``hand.APPROACH_AXIS``):

1. The hand is placed, open, at the pre-grasp pose (x - d a, q), d = ``pregrasp_distance``.
   If it overlaps the table or the object there, or its palm is under the table top, the
   trial ends as ``"collision"``; this is decided by Bullet's closest-point query, without a
   physics step.
2. Approach along +a until contact or the target x. The open hand is first swept along the
   approach kinematically (teleported in ``sweep_step`` increments and checked with
   closest-point queries, no stepping) to the last pose ``sweep_margin`` short of the object,
   or ``table_clearance`` short of the table; from there a fixed constraint (pybullet
   ``JOINT_FIXED`` to the world, moved by ``changeConstraint``) drives the TCP on in physics,
   at ``approach_speed``, until the hand touches anything (at most ``contact_travel``).
   d = 0.20 m by default: the fingers reach 0.095 m beyond the TCP, so a short pre-grasp
   would put grasps inside the object's box into collision before the approach starts.
3. The fingers close (``controller.HandController``) with the final torque tau of the latent
   variables. If no phalanx or the palm touches the object afterwards: ``"no_contact"``. When
   a kinematic replay of the closing (fingers teleported along the controller's free-space
   sequence) brings no phalanx within ``closing_margin`` of the object and no finger onto the
   table, the untouched object cannot be reached by the physical closing either, and the
   trial is a ``"no_contact"`` without stepping.
4. The hand rises by ``lift_height`` along +z of S and holds. The grasp is a ``"success"`` when
   the object has risen by at least ``success_fraction * lift_height`` and still touches the
   hand; otherwise ``"slipped"``.

At 240 Hz a full trial takes about 200 steps (close about 40-80, lift 80, hold 40), a
"no_contact" decided in physics about 100, a "collision" none. Between trials the state saved
right after the world was built (hand parked) is restored with ``pybullet.restoreState``, so
the world is never rebuilt.

Independence of trials. ``restoreState`` restores poses, velocities and joint states, but not
Bullet's collision caches: the per-part contact manifolds of a non-convex object (a compound
of convex parts) survive it, those left by the previous trial change the contact solution of
the next, and an identical grasp could then succeed after one trial and slip after another
(measured on the train set's t-shapes and mugs; convex objects were not affected). So,
before every restore, the object and the hand are first moved apart
(``_OBJECT_PARK``, ``_PARK``) and one collision-detection pass
(``pybullet.performCollisionDetection``) frees those manifolds; the state is restored after
that. The motor targets and forces of all finger joints, the constraint's pose and force and
the controller's state are set again at every placement of the hand. A trial is then a
function of (h, tau, world) alone: the same grasp gives the same outcome and, bit for bit, the
same final object pose, whatever ran before in this client or in a fresh one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pybullet as pb

from simulators.grasping.hand.controller import ControllerConfig, HandController
from simulators.grasping.hand.model import (
    JOINT_LIMITS,
    HandGeometry,
    quat_to_matrix,
    write_hand_urdf,
    wxyz_to_xyzw,
)

__all__ = ["REASONS", "Outcome", "TrialConfig", "GraspTrial", "tcp_pose_matrix"]

#: The possible reasons of an outcome, in the order the trial can end.
REASONS = ("collision", "no_contact", "slipped", "success")

_PARK = (0.0, 0.0, 5.0)  # far above the scene: the hand waits here between trials
_OBJECT_PARK = (0.0, 0.0, -5.0)  # far below the table: the object, while caches are cleared


@dataclass(frozen=True)
class Outcome:
    """Result of one trial.

    Args:
        success: True if the object was lifted and held.
        reason: one of ``REASONS``.
        steps: physics steps the trial took (0 for a collision at the pre-grasp pose).
    """

    success: bool
    reason: str
    steps: int = 0

    def __bool__(self) -> bool:
        return self.success


@dataclass(frozen=True)
class TrialConfig:
    """Timing and geometry of a trial (SI units; the physics runs at 1 / time_step Hz).

    Args:
        time_step: physics time step (s).
        solver_iterations: Bullet's constraint solver iterations per step.
        pregrasp_distance: pre-grasp offset d back along the approach axis (m); the fingers
            reach 0.095 m beyond the TCP, so d must exceed that for grasps near the table.
        sweep_step: increment of the kinematic approach sweep (m).
        sweep_margin: clearance the sweep keeps from the object (m).
        table_clearance: clearance the sweep keeps from the table (m).
        table_top: height of the table top in S (m); a pre-grasp with the palm centre below
            it counts as a collision.
        contact_travel: how far past the swept pose the hand may move in physics (m).
        closing_check: decide trials whose closing fingers cannot reach the object as
            "no_contact" by a kinematic check, without physics (``_closing_may_touch``).
        closing_increments: samples of joint_1, joint_2, joint_3 in that check.
        closing_margin: clearance from the object that counts as "may touch" (m).
        approach_speed: TCP speed of the physical approach (m/s).
        close_steps: maximum steps for the fingers to close.
        settle_steps: steps after all fingers are done, before the lift.
        lift_height: rise of the hand along +z of S (m).
        lift_speed: rise speed (m/s).
        hold_steps: steps held at the top before the success check.
        success_fraction: the object must rise by this fraction of ``lift_height``.
        check_every: steps between contact checks during the close.
        constraint_force: maximum force of the hand's fixed constraint (N).
        controller: finger controller parameters.
    """

    time_step: float = 1.0 / 240.0
    solver_iterations: int = 30
    pregrasp_distance: float = 0.20
    sweep_step: float = 0.004
    sweep_margin: float = 0.002
    table_clearance: float = 0.012
    table_top: float = 0.0
    contact_travel: float = 0.01
    closing_check: bool = True
    closing_increments: tuple[int, int, int] = (12, 8, 6)
    closing_margin: float = 0.01
    approach_speed: float = 0.1
    close_steps: int = 150
    settle_steps: int = 10
    lift_height: float = 0.10
    lift_speed: float = 0.3
    hold_steps: int = 40
    success_fraction: float = 0.5
    check_every: int = 2
    constraint_force: float = 500.0
    controller: ControllerConfig = field(default_factory=ControllerConfig)


def tcp_pose_matrix(position, quaternion) -> np.ndarray:
    """Homogeneous (4, 4) transform of the TCP frame in S from h's position and (w, x, y, z)."""
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(quaternion)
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
            flags=pb.URDF_USE_INERTIA_FROM_FILE,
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
        pb.performCollisionDetection(physicsClientId=c)

    def park(self) -> None:
        """Move the hand, open, out of the scene."""
        self._place_hand(np.asarray(_PARK), np.array([1.0, 0.0, 0.0, 0.0]))

    def _place_hand(self, tcp: np.ndarray, q: np.ndarray) -> None:
        c = self.client
        R = quat_to_matrix(q)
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

    def _tcp_position(self) -> np.ndarray:
        pos, orn = pb.getBasePositionAndOrientation(self.hand, physicsClientId=self.client)
        R = np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
        return np.asarray(pos) + R @ self.tcp_offset

    def _below_table(self, tcp: np.ndarray, q: np.ndarray) -> bool:
        """Is the palm centre under the table top? The table is a solid block, so a hand there
        would have come through it (its thin box alone would not tell)."""
        return float((tcp - quat_to_matrix(q) @ self.tcp_offset)[2]) < self.config.table_top

    def in_collision(self) -> bool:
        """Does the hand, where it is now, overlap the table or the object? (No stepping.)"""
        c = self.client
        for other in (self.table, self.obj):
            if pb.getClosestPoints(self.hand, other, 0.0, physicsClientId=c):
                return True
        return False

    def _sweep(self, start: np.ndarray, q: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, bool]:
        """Last free TCP position on the segment start -> start + d a, and whether the object
        (rather than the table or nothing) ended the sweep.

        Moves the open hand along the approach in ``sweep_step`` increments (teleports and
        closest-point queries, no stepping). The sweep keeps ``sweep_margin`` from the object
        and ``table_clearance`` from the table: the fingertips dip by L (1 - cos tilt), about
        9 mm, while the fingers swing through the vertical, and must not dig into the table. A
        hand that starts closer to the table than that (a low side approach) may go on as long
        as it does not get closer still.
        """
        cfg = self.config
        c = self.client
        orn = wxyz_to_xyzw(q)
        R = quat_to_matrix(q)
        near = pb.getClosestPoints(self.hand, self.table, cfg.table_clearance, physicsClientId=c)
        start_gap = min((pt[8] for pt in near), default=cfg.table_clearance)
        table_gap = max(0.0, min(cfg.table_clearance, start_gap - 1e-3))
        n = int(np.ceil(cfg.pregrasp_distance / cfg.sweep_step))
        free = start
        for i in range(1, n + 1):
            tcp = start + min(i * cfg.sweep_step, cfg.pregrasp_distance) * a
            pb.resetBasePositionAndOrientation(
                self.hand, tuple(tcp - R @ self.tcp_offset), orn, physicsClientId=c
            )
            if pb.getClosestPoints(self.hand, self.obj, cfg.sweep_margin, physicsClientId=c):
                return free, True
            if pb.getClosestPoints(self.hand, self.table, table_gap, physicsClientId=c):
                return free, False
            free = tcp
        return free, False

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
                        self.hand, self.table, cfg.sweep_margin, physicsClientId=c
                    ):
                        return True
            return False
        finally:
            ctrl.reset_open()

    def _touching(self) -> tuple[set[int], set[int]]:
        """(hand links touching anything, hand links touching the object)."""
        contacts = pb.getContactPoints(bodyA=self.hand, physicsClientId=self.client)
        return {ct[3] for ct in contacts}, {ct[3] for ct in contacts if ct[2] == self.obj}

    # -------------------------------------------------------------------- trial
    def run(self, position, quaternion, tau: float, park: bool = True) -> Outcome:
        """Run one trial of grasp h = (position, quaternion) with final finger torque ``tau``.

        Args:
            position: TCP position in S, shape (3,), metres.
            quaternion: TCP orientation (w, x, y, z), shape (4,), unit norm.
            tau: the latent final torque (35 to 40 in the paper).
            park: move the hand out of the scene afterwards; False leaves hand and object where
                the trial ended (for pictures).

        Returns:
            the ``Outcome``.
        """
        cfg = self.config
        c = self.client
        x = np.asarray(position, dtype=float)
        q = np.asarray(quaternion, dtype=float)
        a = quat_to_matrix(q)[:, 2]
        orn = wxyz_to_xyzw(q)
        self.reset()
        start = x - cfg.pregrasp_distance * a
        self._place_hand(start, q)
        if self._below_table(start, q) or self.in_collision():
            if park:
                self.park()
            return Outcome(False, "collision", 0)

        # Approach along +a: a kinematic sweep (no stepping) finds the last pose before the
        # first contact, then the constraint drives the hand the rest of the way in physics.
        free, near_object = self._sweep(start, q, a)
        self._place_hand(free, q)
        steps = 0
        travel = min(cfg.contact_travel, float(np.dot(x - free, a))) if near_object else 0.0
        n_approach = int(np.ceil(travel / (cfg.approach_speed * cfg.time_step)))
        for i in range(1, n_approach + 1):
            target = free + (i / n_approach) * travel * a
            pb.changeConstraint(
                self.constraint,
                tuple(target),
                orn,
                maxForce=cfg.constraint_force,
                physicsClientId=c,
            )
            pb.stepSimulation(physicsClientId=c)
            steps += 1
            links, _ = self._touching()
            if links:
                break
        if cfg.closing_check and not near_object and not self._closing_may_touch():
            if park:
                self.park()
            return Outcome(False, "no_contact", 0)
        hold = self._tcp_position() if steps else free
        pb.changeConstraint(
            self.constraint, tuple(hold), orn, maxForce=cfg.constraint_force, physicsClientId=c
        )

        # Close the fingers.
        self.controller.start_closing(tau)
        settle = 0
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
        _, on_object = self._touching()
        if not on_object:
            if park:
                self.park()
            return Outcome(False, "no_contact", steps)

        # Lift along +z of S and hold.
        z0 = pb.getBasePositionAndOrientation(self.obj, physicsClientId=c)[0][2]
        n_lift = max(1, int(np.ceil(cfg.lift_height / (cfg.lift_speed * cfg.time_step))))
        up = np.array([0.0, 0.0, 1.0])
        for i in range(1, n_lift + cfg.hold_steps + 1):
            target = hold + min(i / n_lift, 1.0) * cfg.lift_height * up
            if i <= n_lift:
                pb.changeConstraint(
                    self.constraint,
                    tuple(target),
                    orn,
                    maxForce=cfg.constraint_force,
                    physicsClientId=c,
                )
            pb.stepSimulation(physicsClientId=c)
            steps += 1
            if i % 24 == 0 and not self._touching()[1]:
                break
        z1 = pb.getBasePositionAndOrientation(self.obj, physicsClientId=c)[0][2]
        held = bool(self._touching()[1])
        if park:
            self.park()
        if held and z1 - z0 >= cfg.success_fraction * cfg.lift_height:
            return Outcome(True, "success", steps)
        return Outcome(False, "slipped", steps)
