r"""The UR5 cell: a grasp h executed by the arm, from the home configuration to the lift.

``ArmCell`` owns a second pybullet client holding the arm (with the hand on its flange, its
hand open) and a copy of the scene's table and object; the grasp itself runs in the
simulator's client with the floating hand (``hand.trial.GraspTrial``), whose pose the arm's
flange would hold. One grasp h = (x, q), approach axis a, pre-grasp distance d:

1. **Reachability** (``reachable``): IK of the pre-grasp pose (x - d a, q) (preferred:
   solutions clear of the table, V and the arm itself whose posture at h keeps the arm's
   links off the table, ``kinematics``), then the straight
   Cartesian approach to h and the lift by ``lift_height`` followed by IK seeded from the
   previous waypoint (``approach_steps`` and ``lift_steps`` waypoints); a pose without an
   IK solution inside the tolerances, or a waypoint whose joints jump by more than
   ``max_joint_step`` (a wrist flip: the TCP would leave the line), is ``"unreachable"``.
2. **Path** (``plan``): a collision-free joint path home -> pre-grasp against the table and V
   (the robot's knowledge, ``collision``), by ``planner.plan_path``; a pre-grasp in collision
   with V, or no path within the budget, is ``"no_path"``; so is an approach or lift along
   which the arm's links (not the hand, which meets the object and may brush the table there
   by design) would touch the table.
3. **Execution**: the smoothed path, time-parameterised within the velocity limits, is
   tracked by the arm's position controllers in physics, against the *true* table and object;
   any contact of the arm or its hand with them is ``"arm_collision"``. The arm's links (all
   but the hand, whose contacts are the trial's business) are then checked against the true
   table and object along the approach and the lift waypoints: contact is ``"arm_collision"``.
4. **Grasp**: the hand trial from the pre-grasp (approach to h, close, lift by the arm's TCP
   path, hold), whose outcome ("collision", "no_contact", "slipped", "success") is the grasp's.

The seed of a grasp's random choices (IK restarts, the planner) is a hash of h and of the
scene's seed, so a grasp's outcome is a function of (h, scene) alone.

**Retry** (the paper recomputes h, at most 3 times, when the planner fails): a grasp planner
calls ``feasibility(h)`` (IK and the path against V: a function of (h, V) alone, cheap next to
a trial) before it commits to h, and recomputes h when it is not "ok"
(``benchmarks/arm_planning.py`` reports first-try and with-retries rates).
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass, field

import numpy as np
import pybullet as pb

from sbi_manifold.rotations import quaternion_to_matrix
from simulators.grasping.hand.base import Hand
from simulators.grasping.hand.hands import as_hand
from simulators.grasping.hand.trial import GraspTrial, Outcome
from simulators.grasping.robot.collision import (
    ArmCollisionChecker,
    CollisionConfig,
    VoxelObstacles,
)
from simulators.grasping.robot.joint_paths import (
    PathPlannerConfig,
    PathResult,
    Trajectory,
    plan_path,
    time_parameterise,
)
from simulators.grasping.robot.kinematics import IKConfig, UR5Arm, check_pose
from simulators.grasping.robot.ur5 import UR5Config
from simulators.grasping.robot.views import (
    ViewsConfig,
    camera_configurations,
    camera_extrinsics_along,
)
from simulators.grasping.world.scene import SceneConfig, World

__all__ = ["ArmConfig", "Reach", "ArmReport", "ArmCell", "grasp_seed"]


@dataclass(frozen=True)
class ArmConfig:
    """The cell's parameters (defaults documented in the modules they configure).

    Args:
        robot: the UR5 and what it carries.
        ik: inverse kinematics.
        collision: the collision model's margins.
        planner: path planning and time parameterisation.
        approach_steps: Cartesian waypoints from the pre-grasp to h.
        lift_steps: Cartesian waypoints of the lift.
        max_joint_step: largest joint change between Cartesian waypoints (rad).
        settle_steps: physics steps after the trajectory before the tracking is measured.
        contact_every: physics steps between contact checks while executing.
        position_gain: the position controllers' gain (pybullet's Kp).
        views: the camera trajectory (``views``).
    """

    robot: UR5Config = field(default_factory=UR5Config)
    ik: IKConfig = field(default_factory=IKConfig)
    collision: CollisionConfig = field(default_factory=CollisionConfig)
    planner: PathPlannerConfig = field(default_factory=PathPlannerConfig)
    approach_steps: int = 10
    lift_steps: int = 5
    max_joint_step: float = 0.35
    settle_steps: int = 40
    contact_every: int = 4
    position_gain: float = 0.2
    views: ViewsConfig = field(default_factory=ViewsConfig)


@dataclass(frozen=True)
class Reach:
    """IK of one grasp: pre-grasp, approach and lift configurations.

    Attributes:
        q_pregrasp: (6,) at the pre-grasp pose, or None.
        waypoints: (A + L, 6) approach (ending at h) then lift configurations, or None.
        position_error: worst TCP position error over all of them (m).
        angle_error: worst TCP angle error (rad).
        seconds: wall time of the IK.
    """

    q_pregrasp: np.ndarray | None
    waypoints: np.ndarray | None
    position_error: float
    angle_error: float
    seconds: float

    @property
    def success(self) -> bool:
        return self.q_pregrasp is not None and self.waypoints is not None


@dataclass
class ArmReport:
    """What the last ``ArmCell.run`` did (for benchmarks and pictures).

    Attributes:
        reason: the outcome's reason.
        reach: the IK answer.
        plan: the planner's answer (None if not reached).
        trajectory: the executed trajectory (None if not reached).
        tracking_error: TCP position error at the end of the execution (m).
        execute_seconds: wall time of the execution in physics.
    """

    reason: str
    reach: Reach | None = None
    plan: PathResult | None = None
    trajectory: Trajectory | None = None
    tracking_error: float = float("nan")
    execute_seconds: float = 0.0


def grasp_seed(h, scene_seed: int) -> int:
    """A 32-bit seed from the bytes of h (7,) float64 and the scene's seed."""
    data = np.asarray(h, dtype=np.float64).tobytes() + str(int(scene_seed)).encode()
    return int.from_bytes(hashlib.sha256(data).digest()[:4], "little")


class ArmCell:
    """The arm that executes grasps in the scenes of one object set (module docstring).

    Args:
        objects: the object set (to rebuild a scene's object in the arm's client).
        trial: the floating-hand trial runner of the simulator (its world is the scene's).
        scene_config: the world's configuration.
        hand: the hand (default: the trial's).
        config: the cell's parameters.
    """

    def __init__(
        self,
        objects,
        trial: GraspTrial,
        scene_config: SceneConfig | None = None,
        hand: Hand | str | None = None,
        config: ArmConfig | None = None,
    ) -> None:
        self.objects = objects
        self.trial = trial
        self.scene_config = scene_config or SceneConfig()
        self.hand = as_hand(hand) if hand is not None else trial.model
        self.config = config or ArmConfig()
        self.client = pb.connect(pb.DIRECT)
        pb.setPhysicsEngineParameter(
            fixedTimeStep=trial.config.time_step,
            numSolverIterations=trial.config.solver_iterations,
            deterministicOverlappingPairs=1,
            physicsClientId=self.client,
        )
        self.arm = UR5Arm(self.client, self.config.robot, self.hand, self.config.ik)
        self.checker = ArmCollisionChecker(self.arm, self.config.collision)
        hand_links = self.arm.hand_links
        n_links = pb.getNumJoints(self.arm.body, physicsClientId=self.client)
        self.arm_links = {-1, *range(n_links)} - hand_links
        self.world: World | None = None
        self._state: int | None = None
        self._scene_seed = 0
        self._views: np.ndarray | None = None
        self.last: ArmReport | None = None

    def close(self) -> None:
        """Disconnect the arm's client."""
        if getattr(self, "client", None) is not None:
            try:
                pb.disconnect(physicsClientId=self.client)
            except pb.error:
                pass
            self.client = None

    # ------------------------------------------------------------------- scene
    def camera_configurations(self) -> np.ndarray:
        """The joint configurations (K, 6) of the camera trajectory (``views``), computed once."""
        if self._views is None:
            self._views = camera_configurations(self.arm, self.config.views, self.checker)
        return self._views

    def camera_extrinsics(self) -> np.ndarray:
        """World -> camera transforms (K, 4, 4) along the camera trajectory, by forward
        kinematics of ``camera_configurations``."""
        return camera_extrinsics_along(self.arm, self.camera_configurations())

    def set_scene(self, latent, fine_volume) -> None:
        """Rebuild the table and object of ``latent`` in the arm's client (unless current)
        and take V (the fine ``TSDFVolume``) as the planner's obstacles."""
        if self.world is None or self.world.latent != latent:
            if self.world is not None:
                self.world.remove()
            self.world = World(self.client, latent, self.objects, self.scene_config)
            self.arm.set_joints(self.arm.home)
            if self._state is not None:
                pb.removeState(self._state, physicsClientId=self.client)
            self._state = pb.saveState(physicsClientId=self.client)
            v = fine_volume
            self.checker.set_obstacles(
                VoxelObstacles(v.grid, v.size, v.origin, self.config.collision.min_height)
            )
            self._scene_seed = int(latent.seed)

    def reset(self) -> None:
        """Restore the scene saved by ``set_scene`` (object at rest) with the arm at home."""
        pb.restoreState(self._state, physicsClientId=self.client)
        self.arm.set_joints(self.arm.home)

    # -------------------------------------------------------------- kinematics
    def reachable(self, h) -> Reach:
        """IK of the pre-grasp, approach and lift of h (7,) (module docstring, step 1)."""
        t0 = time.perf_counter()
        cfg = self.config
        h = np.asarray(h, dtype=float)
        if h.shape != (7,):
            raise ValueError(f"h must have shape (7,) (x, y, z, qw, qx, qy, qz), got {h.shape}")
        x, q = h[:3], h[3:]
        check_pose(x, q, "h")
        a = quaternion_to_matrix(q)[:, 2]
        d = self.trial.config.pregrasp_distance
        rng = np.random.default_rng(grasp_seed(h, self._scene_seed))
        first = self.arm.ik(x - d * a, q, rng=rng, prefer=lambda s: self._good_posture(s, x, q))
        if not first.success:
            return Reach(None, None, np.inf, np.inf, time.perf_counter() - t0)
        lift = self.trial.config.lift_height
        targets = [
            x - d * a * (1 - i / cfg.approach_steps) for i in range(1, cfg.approach_steps + 1)
        ]
        targets += [
            x + np.array([0.0, 0.0, lift * i / cfg.lift_steps])
            for i in range(1, cfg.lift_steps + 1)
        ]
        R = quaternion_to_matrix(q)
        qs, prev = [], first.q
        worst_p, worst_a = first.position_error, first.angle_error
        for target in targets:
            qn = self.arm.ik_near(target, q, prev)
            dp, da = self.arm.pose_error(qn, target, R)
            ok = dp <= cfg.ik.position_tolerance and da <= cfg.ik.angle_tolerance
            if not ok or np.max(np.abs(qn - prev)) > cfg.max_joint_step:
                return Reach(first.q, None, np.inf, np.inf, time.perf_counter() - t0)
            worst_p, worst_a = max(worst_p, dp), max(worst_a, da)
            qs.append(qn)
            prev = qn
        self.arm.set_joints(self.arm.home)
        return Reach(first.q, np.array(qs), worst_p, worst_a, time.perf_counter() - t0)

    def _good_posture(self, q_pregrasp: np.ndarray, x: np.ndarray, q: np.ndarray) -> bool:
        """A pre-grasp configuration worth preferring: clear of the table, V and itself, and
        the posture it leads to at h (IK from it) keeps the arm's links off the table."""
        if not self.checker.valid(q_pregrasp):
            return False
        q_h = self.arm.ik_near(x, q, q_pregrasp)
        return bool(self.checker.arm_table_clearance(q_h) >= 0.0)

    def plan(self, reach: Reach, h) -> PathResult:
        """A path home -> pre-grasp against the table and V (module docstring, step 2)."""
        return plan_path(
            self.checker,
            self.arm.home,
            reach.q_pregrasp,
            self.config.planner,
            seed=grasp_seed(h, self._scene_seed),
        )

    def feasibility(self, h) -> str:
        """ "ok", "unreachable" or "no_path" for grasp h (7,) in the current scene: IK and the
        path against V only, no physics (tens of milliseconds), for a grasp planner's retry."""
        reach = self.reachable(np.asarray(h, dtype=float))
        if not reach.success:
            return "unreachable"
        if not self.approach_clear(reach):
            return "no_path"
        return "ok" if self.plan(reach, h).success else "no_path"

    def approach_clear(self, reach: Reach) -> bool:
        """Do the arm's links (not the hand) stay off the table along the approach and the
        lift (the sphere model, ``collision.ArmCollisionChecker.arm_table_clearance``)?"""
        return bool(np.all(self.checker.arm_table_clearance(reach.waypoints) >= 0.0))

    # --------------------------------------------------------------- execution
    def _touches(self, links: set[int] | None = None, bodies=None) -> bool:
        c = self.client
        bodies = bodies or (self.world.table_id, self.world.object_id)
        for body in bodies:
            for pt in pb.getClosestPoints(self.arm.body, body, 0.0, physicsClientId=c):
                if links is None or pt[3] in links:
                    return True
        return False

    def execute(self, trajectory: Trajectory) -> tuple[bool, float]:
        """Track ``trajectory`` with the position controllers in physics against the true
        scene; (no contact with the table or the object, final TCP position error (m))."""
        cfg = self.config
        c = self.client
        arm = self.arm
        forces = [cfg.robot.max_joint_force] * 6
        gains = [cfg.position_gain] * 6
        n = len(trajectory.t)
        for k in range(n + cfg.settle_steps):
            i = min(k, n - 1)
            pb.setJointMotorControlArray(
                arm.body,
                arm.joints,
                pb.POSITION_CONTROL,
                targetPositions=list(trajectory.q[i]),
                targetVelocities=list(trajectory.qd[i] if k < n else np.zeros(6)),
                forces=forces,
                positionGains=gains,
                physicsClientId=c,
            )
            pb.stepSimulation(physicsClientId=c)
            if k % cfg.contact_every == 0 and pb.getContactPoints(
                bodyA=arm.body, physicsClientId=c
            ):
                return False, float("nan")
        reached = arm.link_pose(arm.tcp_link)[:3, 3]
        target = arm.tcp_pose(trajectory.q[-1])[:3, 3]
        return True, float(np.linalg.norm(reached - target))

    def run(self, h, tau: float, park: bool = True, observe=None) -> Outcome:
        """Execute grasp h (7,) with the latent torque ``tau`` through the whole chain; the
        scene must have been set (``set_scene``). ``observe`` is passed to the trial."""
        if self.world is None:
            raise RuntimeError("ArmCell: call set_scene(latent, fine_volume) first")
        h = np.asarray(h, dtype=float)
        report = ArmReport("unreachable")
        self.last = report
        report.reach = reach = self.reachable(h)
        if not reach.success:
            return Outcome(False, "unreachable", 0)
        report.reason = "no_path"
        if not self.approach_clear(reach):
            return Outcome(False, "no_path", 0)
        report.plan = self.plan(reach, h)
        if not report.plan.success:
            return Outcome(False, "no_path", 0)
        traj = time_parameterise(
            report.plan.path, self.config.robot.velocity_limits, self.config.planner
        )
        report.trajectory = traj
        self.reset()
        t0 = time.perf_counter()
        clear, report.tracking_error = self.execute(traj)
        report.execute_seconds = time.perf_counter() - t0
        report.reason = "arm_collision"
        if not clear:
            return Outcome(False, "arm_collision", 0)
        self.reset()
        for qw in reach.waypoints:
            self.arm.set_joints(qw, open_hand=False)
            if self._touches(self.arm_links):
                return Outcome(False, "arm_collision", 0)
        self.reset()
        extra = {} if observe is None else {"observe": observe}
        outcome = self.trial.run(h[:3], h[3:], tau, park=park, **extra)
        report.reason = outcome.reason
        return outcome
