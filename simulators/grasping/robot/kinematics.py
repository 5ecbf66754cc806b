r"""The UR5 body in a pybullet client: forward kinematics and inverse kinematics with restarts.

**IK.** For a target TCP pose (x*, R*) the joint angles q in Q (the joint limits, ``ur5``)
are sought with pybullet's damped least squares
(``calculateInverseKinematics``, IK_DLS):

    dq = J^T (J J^T + lambda^2 I)^{-1} e,     e = (x* - x(q), orientation error),

run from several starts: the home configuration, then ``restarts`` draws uniform in Q from a
seeded generator. Each start is refined for up to ``rounds`` calls (every call iterates
``iterations`` DLS steps from the previous result), each angle is moved by the whole turns
that bring it nearest home inside the limits, and a candidate is **accepted only when
forward kinematics confirms it**: position error |x(q) - x*| <= ``position_tolerance``
(1 mm) and rotation angle of R(q)^T R* <= ``angle_tolerance`` (1 degree). Among accepted
candidates those meeting an optional preference (the cell prefers collision-free ones:
another elbow or wrist posture often clears what the nearest one hits) come first, and among
them the one nearest the home configuration (Euclidean norm in joint space) is returned. No
accepted candidate: the pose is unreachable (``IKResult.success`` False); nothing raises.

The hand's joints are not ancestors of the TCP link, so their Jacobian columns are zero
and DLS leaves them where they are (open).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as pb

from sbi_manifold.rotations import quaternion_to_matrix
from simulators.grasping.context import UNIT_TOLERANCE
from simulators.grasping.hand.base import Hand
from simulators.grasping.hand.frames import wxyz_to_xyzw
from simulators.grasping.hand.hands import as_hand
from simulators.grasping.robot.ur5 import ARM_JOINTS, UR5Config, write_ur5_urdf

__all__ = ["IKConfig", "IKResult", "UR5Arm", "rotation_angle", "check_pose"]

#: The whole turns a joint angle may be shifted by (``UR5Arm.wrap``).
_TURNS = np.arange(-3, 4)


@dataclass(frozen=True)
class IKConfig:
    """Inverse kinematics parameters.

    Args:
        restarts: random starts after the home start.
        rounds: pybullet IK calls per start (each refines the previous result).
        iterations: DLS iterations per call.
        residual: pybullet's residual threshold.
        position_tolerance: accepted TCP position error (m).
        angle_tolerance: accepted TCP rotation error (rad).
        enough: stop after this many accepted candidates (the nearest to home is kept).
    """

    restarts: int = 12
    rounds: int = 4
    iterations: int = 60
    residual: float = 1e-6
    position_tolerance: float = 1e-3
    angle_tolerance: float = np.deg2rad(1.0)
    enough: int = 3


@dataclass(frozen=True)
class IKResult:
    """One IK answer.

    Attributes:
        q: (6,) joint angles, or None when no start met the tolerances.
        position_error: |x(q) - x*| of q (m), inf without a solution.
        angle_error: rotation angle between R(q) and R* (rad), inf without a solution.
        starts: starts tried.
    """

    q: np.ndarray | None
    position_error: float = float("inf")
    angle_error: float = float("inf")
    starts: int = 0

    @property
    def success(self) -> bool:
        return self.q is not None


def check_pose(position, quaternion, name: str = "pose") -> None:
    """Raise a ValueError unless ``position`` is 3 finite numbers and ``quaternion`` 4 finite
    numbers (w, x, y, z) of unit norm (within ``context.UNIT_TOLERANCE``): IK of anything else
    would end as a silent "unreachable" (pybullet normalises the quaternion, the FK check does
    not). Nothing is returned: the caller's numbers are used as they are."""
    p = np.asarray(position, dtype=float)
    q = np.asarray(quaternion, dtype=float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"{name}: the position must be 3 finite numbers, got {p.tolist()}")
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise ValueError(
            f"{name}: the quaternion must be 4 finite numbers (w, x, y, z), got {q.tolist()}"
        )
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > UNIT_TOLERANCE:
        raise ValueError(
            f"{name}: the quaternion {q.tolist()} is not unit norm (|q| = {norm:.6f}); normalise it"
        )


def rotation_angle(R1: np.ndarray, R2: np.ndarray) -> float:
    """Angle (rad) of the rotation R1^T R2, from its trace."""
    c = (np.trace(R1.T @ R2) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


class UR5Arm:
    """A UR5 body (``ur5.ur5_urdf``) with the hand on its flange, fixed at the configured base.

    Args:
        client: pybullet client id.
        config: the arm.
        hand: the hand (``hand.base.Hand`` or its name); None loads the arm without it.
        ik: inverse kinematics parameters.
    """

    def __init__(
        self,
        client: int,
        config: UR5Config | None = None,
        hand: Hand | str | None = None,
        ik: IKConfig | None = None,
    ) -> None:
        self.client = client
        self.config = config or UR5Config()
        self.hand = None if hand is None else as_hand(hand)
        self.ik_config = ik or IKConfig()
        base = self.config.base_matrix()
        yaw = self.config.base_yaw
        self.body = pb.loadURDF(
            write_ur5_urdf(self.config, self.hand),
            tuple(base[:3, 3]),
            (0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)),
            useFixedBase=True,
            flags=pb.URDF_USE_INERTIA_FROM_FILE | pb.URDF_USE_IMPLICIT_CYLINDER,
            physicsClientId=client,
        )
        names = {}
        movable = []
        for j in range(pb.getNumJoints(self.body, physicsClientId=client)):
            info = pb.getJointInfo(self.body, j, physicsClientId=client)
            names[info[12].decode()] = j  # child link name -> link index
            names[info[1].decode()] = j
            if info[2] != pb.JOINT_FIXED:
                movable.append(j)
        self.joints = [names[n] for n in ARM_JOINTS]
        self.movable = movable
        self._ik_slots = [movable.index(j) for j in self.joints]
        self.tcp_link = names["tcp"]
        self.flange_link = names["flange"]
        self.camera_link = names["camera"]
        self.link_index = names
        self.lower = np.array([lo for lo, _ in self.config.joint_limits])
        self.upper = np.array([hi for _, hi in self.config.joint_limits])
        self.home = np.array(self.config.home, dtype=float)
        #: the hand's controller on the arm's body (it holds the hand open), or None
        self.gripper = self.hand.controller(client, self.body) if self.hand is not None else None
        #: link indices of the hand (and of the TCP link), which touch the object by design
        self.hand_links = {self.tcp_link} | (
            {names[n] for n in self.hand.link_names()} if self.hand is not None else set()
        )
        self.set_joints(self.home)

    # ------------------------------------------------------------------ state
    def set_joints(self, q, open_hand: bool = True) -> None:
        """Teleport the arm to q (6,) at rest (no stepping); ``open_hand``: open the hand too
        (collision checks skip it: nothing else moves it)."""
        for j, v in zip(self.joints, np.asarray(q, dtype=float), strict=True):
            pb.resetJointState(self.body, j, float(v), 0.0, physicsClientId=self.client)
        if open_hand and self.gripper is not None:
            self.gripper.reset_open()

    def joint_positions(self) -> np.ndarray:
        """(6,) current arm joint angles."""
        states = pb.getJointStates(self.body, self.joints, physicsClientId=self.client)
        return np.array([s[0] for s in states])

    def link_pose(self, link: int) -> np.ndarray:
        """(4, 4) world pose of a link's URDF frame (forward kinematics of the current state)."""
        state = pb.getLinkState(
            self.body, link, computeForwardKinematics=True, physicsClientId=self.client
        )
        T = np.eye(4)
        T[:3, :3] = np.array(pb.getMatrixFromQuaternion(state[5])).reshape(3, 3)
        T[:3, 3] = state[4]
        return T

    def tcp_pose(self, q=None) -> np.ndarray:
        """(4, 4) TCP pose in S at q (default: the current state; q moves the arm there)."""
        if q is not None:
            self.set_joints(q)
        return self.link_pose(self.tcp_link)

    def camera_extrinsic(self, q=None) -> np.ndarray:
        """(4, 4) world -> camera transform (OpenCV axes) at q, from forward kinematics."""
        if q is not None:
            self.set_joints(q)
        T = self.link_pose(self.camera_link)
        ext = np.eye(4)
        ext[:3, :3] = T[:3, :3].T
        ext[:3, 3] = -T[:3, :3].T @ T[:3, 3]
        return ext

    def wrap(self, q: np.ndarray, reference: np.ndarray | None = None) -> np.ndarray:
        """q with every joint shifted by whole turns (k in -3..3) to the value nearest
        ``reference`` (default: home) inside the limits (the smallest k on a tie; q itself
        where no shift is inside), then clipped to the limits."""
        q = np.asarray(q, dtype=float)
        ref = self.home if reference is None else np.asarray(reference, dtype=float)
        shifted = q[:, None] + 2 * np.pi * _TURNS  # (6, 7)
        inside = (self.lower[:, None] - 1e-9 <= shifted) & (shifted <= self.upper[:, None] + 1e-9)
        gap = np.where(inside, np.abs(shifted - ref[:, None]), np.inf)
        best = shifted[np.arange(len(q)), np.argmin(gap, axis=1)]
        return np.clip(np.where(inside.any(axis=1), best, q), self.lower, self.upper)

    # --------------------------------------------------------------------- IK
    def pose_error(
        self, q: np.ndarray, position, R: np.ndarray, link: int | None = None
    ) -> tuple[float, float]:
        """(position error (m), angle error (rad)) of the TCP (or ``link``) at q against
        (position, R)."""
        self.set_joints(q, open_hand=False)  # (the hand is not on the TCP's chain)
        T = self.link_pose(self.tcp_link if link is None else link)
        return float(np.linalg.norm(T[:3, 3] - position)), rotation_angle(T[:3, :3], R)

    def _refine(
        self, start: np.ndarray, position, orn, link: int | None = None, reference=None
    ) -> np.ndarray:
        cfg = self.ik_config
        q = start
        for _ in range(cfg.rounds):
            self.set_joints(q, open_hand=False)  # (DLS leaves the hand's joints as they are)
            full = pb.calculateInverseKinematics(
                self.body,
                self.tcp_link if link is None else link,
                list(position),
                orn,
                maxNumIterations=cfg.iterations,
                residualThreshold=cfg.residual,
                physicsClientId=self.client,
            )
            q = self.wrap(np.array([full[s] for s in self._ik_slots]), reference)
        return q

    def ik_near(self, position, quaternion, q_seed) -> np.ndarray:
        """IK refined from ``q_seed`` (6,) alone, every joint kept within half a turn of it (a
        continuation along a Cartesian line); the caller checks the error (``pose_error``)."""
        check_pose(position, quaternion, "ik_near")
        seed = np.asarray(q_seed, dtype=float)
        if seed.shape != (6,) or not np.all(np.isfinite(seed)):
            raise ValueError(f"ik_near: q_seed must be 6 finite joint angles, got {seed.tolist()}")
        return self._refine(
            seed, np.asarray(position, dtype=float), wxyz_to_xyzw(quaternion), reference=seed
        )

    def ik(
        self,
        position,
        quaternion,
        rng: np.random.Generator | None = None,
        seed: int = 0,
        link: int | None = None,
        prefer=None,
    ) -> IKResult:
        """Joint angles placing the TCP at (position (3,), quaternion (w, x, y, z)) (module
        docstring); an unreachable pose gives ``IKResult(q=None)``.

        Args:
            position: TCP position in S (m).
            quaternion: TCP orientation, unit (w, x, y, z).
            rng: generator of the random starts (default: ``numpy.random.default_rng(seed)``).
            seed: seed of the default generator.
            link: the link to place (default: the TCP; e.g. ``camera_link``).
            prefer: optional predicate q -> bool (e.g. collision-free): accepted candidates
                that satisfy it come first, then the nearest to home; the search stops after
                ``enough`` preferred ones.
        """
        cfg = self.ik_config
        check_pose(position, quaternion, "ik")
        position = np.asarray(position, dtype=float)
        R = quaternion_to_matrix(quaternion)
        orn = wxyz_to_xyzw(quaternion)
        rng = rng if rng is not None else np.random.default_rng(seed)
        starts = [self.home] + [rng.uniform(self.lower, self.upper) for _ in range(cfg.restarts)]
        best: tuple[tuple[bool, float], np.ndarray, float, float] | None = None
        preferred = 0
        tried = 0
        for start in starts:
            tried += 1
            q = self._refine(start, position, orn, link)
            dp, da = self.pose_error(q, position, R, link)
            if dp <= cfg.position_tolerance and da <= cfg.angle_tolerance:
                good = prefer is None or bool(prefer(q))
                preferred += good
                rank = (not good, float(np.linalg.norm(q - self.home)))
                if best is None or rank < best[0]:
                    best = (rank, q, dp, da)
                if preferred >= cfg.enough:
                    break
        self.set_joints(self.home)
        if best is None:
            return IKResult(None, starts=tried)
        return IKResult(best[1], best[2], best[3], tried)
