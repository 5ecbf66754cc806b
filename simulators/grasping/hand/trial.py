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
3. **Close.** The fingers close at h with the final torque tau of the latent variables, by the
   hand's own controller (``Hand.controller``, the ``base.HandControl`` vocabulary; the
   Robotiq's ``controller.HandController`` at ``close_speed`` 0.6 rad/s on joint_1, about
   90 mm/s at the fingertips, inside the real hand's 22-110 mm/s; the parallel jaw's
   ``parallel_jaw.ParallelJawController`` at 50 mm/s per jaw). Fingers collide with the palm and
   with each other. If no phalanx touches the object afterwards: ``"no_contact"``. When a
   kinematic replay of the closing brings no phalanx within ``closing_margin`` of the object and
   no finger onto the table, the trial is a ``"no_contact"`` without stepping.
4. **Lift and hold.** Once closed, the fingers press with the same torques (the jaws with the
   same force) as constant joint forces (``TrialConfig.grip`` = "torque",
   ``HandControl.grip``). The hand
   rises by ``lift_height`` (0.10 m) along +z of S in ``lift_height / lift_speed`` (0.5 s) on
   a minimum-jerk profile (it starts and stops at rest, as an arm does; a constant-speed lift
   stopped within one step decelerates the object at about 5 g), then holds for
   ``hold_time`` (1 s). The grasp is a ``"success"`` when, at the end of the hold, the object
   (i) has risen by at least ``lift_height - max_slip``, (ii) has moved by less than
   ``max_slip`` (2 cm) relative to the hand during the hold, (iii) moves in the hand at less
   than ``max_speed`` over the last ``rest_window`` of the hold, and (iv) is pressed by at
   least ``min_fingers`` fingers (2) with a normal force of at least ``min_normal_force`` each
   (``TrialConfig.held`` on the measured ``Hold``). Otherwise it is ``"slipped"``: a grasp that
   holds for a fraction of a second and then falls, slides or rests on a single finger is not
   a success. The hold ends early once the object has left the fingers or slid by
   ``max_slip``: nothing later can make it a success.

Convergence. Every duration of the protocol is a time (``TrialConfig.steps`` converts it), so
a finer time step refines the numerics and nothing else. Bullet's iterative solver leaves a
held object creeping in the fingers when it is not converged; holding the grip by joint
forces instead of saturated velocity motors (a saturated motor is one more constraint row per
joint, coupled to the contacts it pushes against) stops that creep. The labels still depend
somewhat on the numerics (mostly through the closing): ``benchmarks/trial_convergence.py``
measures each setting's agreement with a refined reference and its cost.

A "collision" or a kinematic "no_contact" takes no step. Between trials the state saved right
after the world was built (hand parked) is restored with ``pybullet.restoreState``, so the
world is never rebuilt.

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
from simulators.grasping.hand.approach import KinematicChecks
from simulators.grasping.hand.base import Hand
from simulators.grasping.hand.frames import wxyz_to_xyzw
from simulators.grasping.hand.hands import as_hand
from simulators.grasping.hand.protocol import HAND_REASONS, REASONS, Hold, Outcome, TrialConfig
from simulators.grasping.hand.stress import StressTest

__all__ = ["REASONS", "HAND_REASONS", "Outcome", "TrialConfig", "GraspTrial", "tcp_pose_matrix"]

_PARK = (0.0, 0.0, 5.0)  # far above the scene: the hand waits here between trials
_OBJECT_PARK = (0.0, 0.0, -5.0)  # far below the table: the object, while caches are cleared


def tcp_pose_matrix(position, quaternion) -> np.ndarray:
    """Homogeneous (4, 4) transform of the TCP frame in S from h's position and (w, x, y, z)."""
    T = np.eye(4)
    T[:3, :3] = quaternion_to_matrix(quaternion)
    T[:3, 3] = np.asarray(position, dtype=float)
    return T


class GraspTrial(KinematicChecks, StressTest):
    """Runs trials of one hand against one table and one object in a pybullet client.

    The hand is loaded once; ``set_world`` attaches a table and an object (a new scene) and
    saves the simulation state with the hand parked out of the scene. Every ``run`` restores
    that state (``pybullet.restoreState``, a few microseconds) before placing the hand, so
    consecutive trials share one world and do not depend on each other.

    Args:
        client: pybullet client id (DIRECT).
        table: body id of the table, or None to attach a world later.
        obj: body id of the object (its current pose is its resting pose), or None.
        config: trial parameters (default: the hand's, ``base.Hand.default_trial``).
        hand: the hand (``base.Hand``, a registered name, or the Robotiq's ``HandGeometry``;
            default the Robotiq 3F).
    """

    def __init__(
        self,
        client: int,
        table: int | None = None,
        obj: int | None = None,
        config: TrialConfig | None = None,
        hand: Hand | str | None = None,
    ) -> None:
        self.client = client
        #: the hand (``base.Hand``) whose body ``self.hand`` is
        self.model = as_hand(hand)
        self.config = config or self.model.default_trial()
        c = client
        pb.setPhysicsEngineParameter(
            fixedTimeStep=self.config.time_step,
            numSolverIterations=self.config.solver_iterations,
            deterministicOverlappingPairs=1,
            physicsClientId=c,
        )
        self.hand = pb.loadURDF(
            self.model.urdf_path(),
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
                lateralFriction=self.model.friction,
                frictionAnchor=1,
                physicsClientId=c,
            )
        self.tcp_offset = self.model.tcp_offset
        self.controller = self.model.controller(c, self.hand, self.config)
        self._finger_of_link = self.controller.finger_of_link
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
        #: the ``Hold`` measured at the end of the last trial that lifted the object, else None
        self.hold: Hold | None = None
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
        self._iterations(self.config.solver_iterations)

    def _iterations(self, n: int) -> None:
        pb.setPhysicsEngineParameter(numSolverIterations=n, physicsClientId=self.client)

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

    def object_in_hand(self) -> np.ndarray:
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
        every, settle_steps = cfg.steps(cfg.check_interval), cfg.steps(cfg.settle_time)
        for i in range(cfg.steps(cfg.close_time)):
            pb.stepSimulation(physicsClientId=c)
            steps += 1
            if (i + 1) % every == 0:
                _, on_object = self._touching()
                self.controller.update(on_object, every)
                if self.controller.missed:
                    break
                if self.controller.done:
                    settle += every
                    if settle >= settle_steps:
                        break
        return steps

    def _lift_and_hold(self, x: np.ndarray, orn) -> tuple[int, bool]:
        """Lift by ``lift_height`` and hold for ``hold_time``; (steps, held by the success
        rule, ``TrialConfig.held``). The hold ends early once the object has left the fingers
        or slipped by ``max_slip``: no later state can make it a success."""
        cfg = self.config
        c = self.client
        self._z0 = pb.getBasePositionAndOrientation(self.obj, physicsClientId=c)[0][2]
        n_lift, n_hold = cfg.lift_steps, cfg.hold_steps
        window_start = n_lift + n_hold - min(n_hold, cfg.steps(cfg.rest_window))
        drop_every = cfg.steps(cfg.drop_interval)
        up = np.array([0.0, 0.0, 1.0])
        torque = cfg.grip == "torque"
        if torque:
            self.controller.grip()
        self._iterations(cfg.hold_iterations or cfg.solver_iterations)
        for i in range(1, n_lift + n_hold + 1):
            if torque:
                self.controller.apply_grip()
            if i <= n_lift:
                target = x + cfg.lift_fraction(i) * cfg.lift_height * up
                pb.changeConstraint(
                    self.constraint,
                    tuple(target),
                    orn,
                    maxForce=cfg.constraint_force,
                    physicsClientId=c,
                )
            pb.stepSimulation(physicsClientId=c)
            if i == n_lift:
                self._hold_start = self.object_in_hand()  # the grasp has settled
                self._window_start = (self._hold_start, i)
            if i == window_start:
                self._window_start = (self.object_in_hand(), i)
            if i > n_lift and (i - n_lift) % drop_every == 0:
                slip = np.linalg.norm(self.object_in_hand() - self._hold_start)
                if slip >= cfg.max_slip or not self._touching()[1]:
                    self.hold = self.measure_hold(i - self._window_start[1])
                    return i, False
        self.hold = self.measure_hold(n_lift + n_hold - self._window_start[1])
        return n_lift + n_hold, cfg.held(self.hold)

    def measure_hold(self, window_steps: int) -> Hold:
        """The ``Hold`` of the current state against the start of the last hold: rise since
        before the lift, slip in the hand since the hold began, and the mean speed in the hand
        over the last ``window_steps`` steps (since the window's mark)."""
        c = self.client
        now = self.object_in_hand()
        start = self._window_start[0]
        speed = float(np.linalg.norm(now - start)) / (max(window_steps, 1) * self.config.time_step)
        z = pb.getBasePositionAndOrientation(self.obj, physicsClientId=c)[0][2]
        return Hold(
            rise=float(z - self._z0),
            slip=float(np.linalg.norm(now - self._hold_start)),
            speed=speed,
            forces=self.finger_forces(),
        )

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
        self.hold = None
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
