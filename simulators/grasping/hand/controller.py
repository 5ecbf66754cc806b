"""Underactuated closing of the Robotiq 3-finger hand.

The real hand has four actuators: one per finger (a linkage drives joint_1, joint_2, joint_3
of that finger) and one for the scissor joints of fingers 1 and 2. Each finger closes as a
rigid unit about joint_1 until its phalanges meet resistance; then joint_2 closes (the middle
phalanx wraps) and, once that phalanx is blocked too, joint_3 (the distal phalanx wraps). The
model reproduces this with a small state machine per finger, updated every few physics steps:

    phase 0: joint_1 driven closed, joint_2 and joint_3 held at their open angles
    phase 1: joint_1 keeps pushing, joint_2 driven closed, joint_3 held
    phase 2: joint_1 and joint_2 keep pushing, joint_3 driven closed
    phase 3: all three push (the finger is wrapped or fully closed)

A joint counts as blocked when a phalanx at or beyond it touches the object, when its speed
falls below ``stall_speed`` while driven, or when it reaches its closed limit.

Torque. The paper's latent "final torque applied by the fingers", tau ~ U(35, 40), sets the
motor torque limits (Bullet's ``force`` of a VELOCITY_CONTROL motor, in N m):

    T_1 = torque_scale * tau,   T_2 = ratio_2 * T_1,   T_3 = ratio_3 * T_1,

with ``torque_scale = 0.05`` by default, i.e. 1.75 to 2.0 N m on joint_1. With the contact
about 0.1 m from joint_1 this gives 17 to 20 N per finger and 50 to 60 N for the hand, the
upper end of the real hand's 15-60 N grip force range.

Modes (the scissor angle s of fingers 1 and 2; positive s turns their closing directions
towards each other, see ``hand.py``): basic s = 0; wide s = -0.19 (contacts spread apart,
for large objects); pinch s = +0.19 (fingertips converge on the middle finger's); scissor:
fingers 1 and 2 start at s = -0.19 and the scissor joints are driven to +0.19 with T_1, the
joint_1 of fingers 1 and 2 held at ``scissor_bend`` (their phalanges lean 0.35 rad inwards,
so that the fingertips swing sideways about the scissor axes) and the middle finger held open:
the two fingers clamp an object of about 2 to 6 cm between their side faces.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as pb

from simulators.grasping.hand.model import FINGERS, JOINT_LIMITS

__all__ = ["MODES", "ControllerConfig", "HandController", "joint_torque_limits"]

#: Scissor angle (rad) of fingers 1 and 2 in each grasp mode, at the start of the closing.
MODES = {"basic": 0.0, "wide": -0.19, "pinch": 0.19, "scissor": -0.19}


@dataclass(frozen=True)
class ControllerConfig:
    """Parameters of the closing controller.

    Args:
        mode: "basic", "pinch", "wide" or "scissor".
        torque_scale: joint_1 motor torque limit per unit of the latent tau (N m).
        ratio_2: joint_2 torque limit relative to joint_1's.
        ratio_3: joint_3 torque limit relative to joint_1's.
        close_speed: target closing speed of a driven joint (rad/s); 0.6 rad/s moves the
            fingertips, 0.15 m from joint_1, at about 90 mm/s (the real hand: 22-110 mm/s).
        hold_force: torque limit of the position motors that hold joints not yet driven (N m).
        stall_speed: a driven joint slower than this (rad/s) counts as blocked.
        min_phase_time: time a phase lasts at least before a stall can end it (s).
        scissor_bend: joint_1 angle of fingers 1 and 2 in scissor mode (rad).
    """

    mode: str = "basic"
    torque_scale: float = 0.05
    ratio_2: float = 0.6
    ratio_3: float = 0.4
    close_speed: float = 0.6
    hold_force: float = 2.0
    stall_speed: float = 0.05
    min_phase_time: float = 8.0 / 240.0
    scissor_bend: float = 0.75

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {sorted(MODES)}, got {self.mode!r}")
        if self.torque_scale <= 0:
            raise ValueError(f"torque_scale must be positive, got {self.torque_scale}")


def joint_torque_limits(
    tau: float, config: ControllerConfig | None = None
) -> tuple[float, float, float]:
    """Motor torque limits (T_1, T_2, T_3) in N m of a finger's joints for the latent ``tau``.

    T_1 = torque_scale * tau, T_2 = ratio_2 * T_1, T_3 = ratio_3 * T_1 (module docstring).
    """
    cfg = config or ControllerConfig()
    t1 = cfg.torque_scale * float(tau)
    return t1, cfg.ratio_2 * t1, cfg.ratio_3 * t1


class HandController:
    """Drives the finger motors of one loaded hand body.

    Args:
        client: pybullet client id.
        body: the hand's body id (loaded from ``hand.write_hand_urdf``).
        config: controller parameters.
        time_step: the physics time step (s), to count phase times in steps.
    """

    def __init__(
        self,
        client: int,
        body: int,
        config: ControllerConfig | None = None,
        time_step: float = 1.0 / 240.0,
    ) -> None:
        self.client = client
        self.time_step = float(time_step)
        self.body = body
        self.config = config or ControllerConfig()
        names = {}
        for j in range(pb.getNumJoints(body, physicsClientId=client)):
            info = pb.getJointInfo(body, j, physicsClientId=client)
            names[info[1].decode()] = j
        #: joint indices per finger, (joint_1, joint_2, joint_3)
        self.finger_joints = {f: tuple(names[f"{f}_joint_{k}"] for k in (1, 2, 3)) for f in FINGERS}
        #: scissor joint indices of fingers 1 and 2
        self.scissor_joints = (names["palm_finger_1_joint"], names["palm_finger_2_joint"])
        # Links that count as "beyond joint k" of a finger: the child links of joints k..3.
        self._links_beyond = {
            f: [set(js[k:]) for k in range(3)] for f, js in self.finger_joints.items()
        }
        #: link index -> finger, for the finger forces: link_0 (before joint_1), link_1..link_3
        self.finger_of_link = {
            link: f for f, js in self.finger_joints.items() for link in (js[0] - 1, *js)
        }
        self.revolute = sorted(
            v
            for v in names.values()
            if pb.getJointInfo(body, v, physicsClientId=client)[2] == pb.JOINT_REVOLUTE
        )
        self._open = {}
        for js in self.finger_joints.values():
            for k, j in enumerate(js):
                lo, hi = JOINT_LIMITS[f"joint_{k + 1}"]
                self._open[j] = lo if k < 2 else hi
        self._closed_sign = {
            js[k]: (1.0 if k < 2 else -1.0) for js in self.finger_joints.values() for k in range(3)
        }
        self.phase = dict.fromkeys(FINGERS, 0)
        self._phase_steps = dict.fromkeys(FINGERS, 0)
        self._missed = dict.fromkeys(FINGERS, False)
        self.tau = 0.0
        self._scissor_driving = False
        self._grip: tuple[list[int], list[float]] = ([], [])

    # ------------------------------------------------------------------ setup
    def open_angles(self) -> dict[int, float]:
        """Joint index -> angle of the open hand in the configured mode."""
        angles = dict(self._open)
        s = MODES[self.config.mode]
        for j in self.scissor_joints:
            angles[j] = s
        if self.config.mode == "scissor":
            for f in ("finger_1", "finger_2"):
                angles[self.finger_joints[f][0]] = self.config.scissor_bend
        return angles

    def reset_open(self) -> None:
        """Teleport the fingers to the open pose and hold them there (no stepping)."""
        c = self.client
        angles = self.open_angles()
        for j, a in angles.items():
            pb.resetJointState(self.body, j, a, 0.0, physicsClientId=c)
        joints = list(angles)
        pb.setJointMotorControlArray(
            self.body,
            joints,
            pb.POSITION_CONTROL,
            targetPositions=[angles[j] for j in joints],
            forces=[self.config.hold_force] * len(joints),
            physicsClientId=c,
        )
        self.phase = dict.fromkeys(FINGERS, 0)
        self._phase_steps = dict.fromkeys(FINGERS, 0)
        self._missed = dict.fromkeys(FINGERS, False)
        self._scissor_driving = False
        self._grip = ([], [])

    def _torque(self, k: int) -> float:
        return joint_torque_limits(self.tau, self.config)[k]

    def _drive(self, joint: int, k: int) -> None:
        pb.setJointMotorControl2(
            self.body,
            joint,
            pb.VELOCITY_CONTROL,
            targetVelocity=self._closed_sign[joint] * self.config.close_speed,
            force=self._torque(k),
            physicsClientId=self.client,
        )

    # ------------------------------------------------------------------ grip
    def grip(self) -> None:
        """Hold the grasp with constant torques: every driven finger joint (k <= its finger's
        phase) gets the torque T_k of the latent tau, applied as a joint force by
        :meth:`apply_grip` before every step, instead of a velocity motor saturated at T_k.

        Same torques, but the constraint solver then only solves the contacts: a saturated
        velocity motor is one more constraint row per joint, coupled to the contacts it
        pushes against, and at a few tens of solver iterations that coupling leaves the held
        object sliding in the fingers (``hand.trial``).
        """
        c = self.client
        joints, torques = [], []
        if not self._scissor_driving:
            for f, js in self.finger_joints.items():
                for k in range(min(self.phase[f], 2) + 1):
                    joints.append(js[k])
                    torques.append(self._closed_sign[js[k]] * self._torque(k))
        if joints:
            pb.setJointMotorControlArray(
                self.body, joints, pb.VELOCITY_CONTROL, forces=[0.0] * len(joints),
                physicsClientId=c,
            )  # fmt: skip
        self._grip = (joints, torques)

    def apply_grip(self) -> None:
        """Apply the grip torques of :meth:`grip` for the next step (Bullet clears them after
        every step)."""
        joints, torques = self._grip
        if joints:
            pb.setJointMotorControlArray(
                self.body, joints, pb.TORQUE_CONTROL, forces=torques, physicsClientId=self.client
            )

    # ---------------------------------------------------------------- closing
    def start_closing(self, tau: float) -> None:
        """Start closing with final torque ``tau`` (the paper's latent, 35 to 40)."""
        self.tau = float(tau)
        if self.config.mode == "scissor":
            t = self.config.torque_scale * self.tau
            pb.setJointMotorControlArray(
                self.body,
                list(self.scissor_joints),
                pb.VELOCITY_CONTROL,
                targetVelocities=[self.config.close_speed] * 2,
                forces=[t, t],
                physicsClientId=self.client,
            )
            self._scissor_driving = True
            # In scissor mode the middle finger stays open and fingers 1, 2 only rotate.
            self.phase = dict.fromkeys(FINGERS, 3)
            return
        for f, js in self.finger_joints.items():
            self.phase[f] = 0
            self._phase_steps[f] = 0
            self._drive(js[0], 0)

    def update(self, touching_links: set[int], steps: int) -> None:
        """Advance the per-finger state machines.

        Args:
            touching_links: link indices of the hand currently touching the object (the table
                blocks a finger through the stall test instead).
            steps: physics steps since the previous update.
        """
        if self._scissor_driving:
            return
        states = None
        for f, js in self.finger_joints.items():
            k = self.phase[f]
            if k >= 3:
                continue
            self._phase_steps[f] += steps
            blocked = bool(touching_links & self._links_beyond[f][k])
            at_limit = False
            if not blocked:
                if states is None:
                    states = pb.getJointStates(
                        self.body, self.revolute, physicsClientId=self.client
                    )
                    states = {j: s for j, s in zip(self.revolute, states, strict=True)}
                pos, vel = states[js[k]][0], states[js[k]][1]
                lo, hi = JOINT_LIMITS[f"joint_{k + 1}"]
                at_limit = pos > hi - 0.02 if k < 2 else pos < lo + 0.02
                stalled = (
                    self._phase_steps[f] * self.time_step >= self.config.min_phase_time - 1e-9
                    and abs(vel) < self.config.stall_speed
                )
                blocked = at_limit or stalled
            if blocked:
                if k == 0 and not touching_links & self._links_beyond[f][0]:
                    self._missed[f] = bool(at_limit)
                self.phase[f] = k + 1
                self._phase_steps[f] = 0
                if k + 1 < 3:
                    self._drive(js[k + 1], k + 1)

    @property
    def done(self) -> bool:
        """True when every finger is wrapped, blocked or fully closed (phase 3), or swung its
        proximal phalanx to the closed limit without touching the object (its middle and
        distal phalanges go on wrapping while the hand lifts; the closing stage need not
        wait for them)."""
        return all(p >= 3 or self._missed[f] for f, p in self.phase.items())

    @property
    def missed(self) -> bool:
        """True when every proximal phalanx swung to its closed limit without touching the
        object: the proximal phalanges then cross the hand's axis, having swept the space
        between the fingers, so an object of the sets' sizes (3 cm and more) is out of reach."""
        return all(self._missed.values())

    def closing_poses(self, increments: tuple[int, ...]) -> list[list[tuple[int, float]]] | None:
        """The closing in free space as the controller follows it, for the kinematic check of
        the trial: joint_1 of every finger from open to closed in ``increments[0]`` steps,
        then joint_2 in ``increments[1]``, then joint_3 in ``increments[2]``; each pose a list
        of (joint, angle). None in the scissor mode, whose closing has no such replay."""
        if self.config.mode == "scissor":
            return None
        joints = list(self.finger_joints.values())
        start = self.open_angles()
        ends = (JOINT_LIMITS["joint_1"][1], JOINT_LIMITS["joint_2"][1], JOINT_LIMITS["joint_3"][0])
        poses = []
        for k, n in enumerate(increments[:3]):
            for angle in np.linspace(start[joints[0][k]], ends[k], n + 1)[1:]:
                poses.append([(js[k], float(angle)) for js in joints])
        return poses

    def joint_angles(self) -> np.ndarray:
        """Current angles of the 11 revolute joints, shape (11,), in joint-index order."""
        states = pb.getJointStates(self.body, self.revolute, physicsClientId=self.client)
        return np.array([s[0] for s in states])

    finger_angles = joint_angles
