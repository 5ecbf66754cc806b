r"""A parallel-jaw gripper written from the published dimensions of the Franka Hand.

**Model** (SI units; the Franka Hand's data sheet and its public description): two prismatic
fingers on a hand body, 80 mm of stroke (0 to 40 mm per finger), continuous grip force 70 N
(140 N at most), mass 0.73 kg; the fingers' base 58.4 mm in front of the flange, the TCP
between the finger pads 103.4 mm in front of it. Boxes for every shape (fast in Bullet):

- ``hand``, the base link: the body, 204 x 63 x 58.4 mm (x: the closing axis, z: the
  approach), 0.61 kg, its origin at the body's centre, so that its back face, which the UR5's
  coupling holds, lies ``mount_depth`` = 29.2 mm behind it and the TCP at
  ``tcp_offset`` = (0, 0, 74.2 mm);
- ``left_finger`` / ``right_finger`` (on +x / -x of E): a finger 10 x 20 x 54 mm, 50 g, on a
  prismatic joint along +-x at the body's front face, its position d in [0, 0.04] m the
  distance of its pad's inner face from the hand's axis (d = 0.04: open, the pads 80 mm
  apart); each carries a ``*_pad`` link (fixed), 4 x 20 x 18 mm, 10 g, the finger's inner face
  near its tip, centred on the TCP plane: the pads span 9 mm on either side of the TCP along
  the approach, the fingertips reach ``tip_reach`` = 9 mm beyond it.

The frames are those of every hand (``frames``): z of E is the approach, the fingers close
along x. Inertias are those of the solid boxes, I = m (b^2 + c^2) / 12 (``urdf.box_inertia``).

**Controller** (``ParallelJawController``): the latent final torque tau ~ U(35, 40) of the
paper sets the grip force F = ``force_scale`` tau per finger, 61 to 70 N at the default 1.75 N
per unit (the upper end of the continuous force; clipped at ``max_force``). Closing: both
fingers are driven by velocity motors at ``close_speed`` (50 mm/s) with the force limit F; a
finger counts as done when a link of it touches the object, when it has stalled (slower than
``stall_speed`` after ``min_phase_time``) or when it reaches its closed limit. Both fingers
closed on nothing is a miss (``missed``): the object lies outside the jaws. Hold: the
velocity motors are switched off and F is applied as a constant joint force every step
(``grip`` / ``apply_grip``), as the Robotiq's torque grip does: the solver then solves the
contacts alone. Two jaws pressed with equal constant forces leave the pair, and the object
between them, free to drift along the closing axis (nothing restores their common position);
the real hand's jaws are geared to move symmetrically. The hold restores that coupling as
joint forces: the jaw that stands further out is pushed in by
k (d_left - d_right) + c (v_left - v_right) more, the other by as much less (k = 1500 N/m,
c = 5 N s/m: 1 mm of asymmetry costs 1.5 N). The forces are explicit, so they are stable only
while a step resolves them: a common shift s of the jaws and the object (mass m >= 0.12 kg,
the jaws alone) meets the stiffness 4 k, omega = sqrt(4 k / m) <= 224 rad/s, and the damping
4 c; omega dt <= 0.93 and 4 c dt / m <= 0.69 up to dt = 1/240 s (10^4 N/m, which holds as well
at 1/480 s, loses every grasp at 1/240 s).

**What the pipeline asks of it** (``base.Hand``): the open hand of the clearance check has
both fingers at d = 0.04; the prior's modes are the paper's five approaches at four spins
(``frames.approach_modes``) that close along a horizontal axis of S: the top-down approach at
its four spins (closing along +-x and +-y of S) and each side approach at the two spins whose
jaws close horizontally (a side grasp closing vertically would put the lower jaw into the
table): 4 + 8 = 12 modes; its hand view reads 9 x 6 x 7 points, 1.2-1.25 cm apart, over x in
[-5, 5] cm (the open pads at +-4 cm), y in [-3, 3] cm, z from 6 cm behind the TCP to 1.5 cm
beyond it (``benchmarks/network_variants.py``: on held-out scenes they rank grasps better
than 6 x 4 x 6 points, 1.5-2 cm apart); it holds
objects whose shortest side is below 7.5 cm (the 8 cm opening, less a margin) and whose
longest is 3 to 12 cm.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
import pybullet as pb

from simulators.grasping.hand.base import Hand, ObjectSizes
from simulators.grasping.hand.frames import approach_modes, closing_axes
from simulators.grasping.hand.urdf import box_link, joint

__all__ = ["JAWS", "JawGeometry", "JawControl", "ParallelJaw", "ParallelJawController"]

#: The jaws (finger names), on +x and -x of E.
JAWS = ("left", "right")


@dataclass(frozen=True)
class JawGeometry:
    """Dimensions of the parallel jaw (m, kg; defaults: the Franka Hand's).

    Args:
        body_size: the hand body's box (x across the jaws, y, z along the approach).
        tcp_from_mount: the TCP's distance in front of the mounting face (the flange).
        finger_size: a finger's box (x thickness, y width, z length from its base).
        pad_size: a pad's box (x thickness, y width, z height).
        stroke: travel of each finger, d in [0, stroke] (40 mm: 80 mm between the pads).
        masses: body, one finger, one pad.
        finger_friction: lateral friction of the hand's links.
    """

    body_size: tuple[float, float, float] = (0.204, 0.063, 0.0584)
    tcp_from_mount: float = 0.1034
    finger_size: tuple[float, float, float] = (0.010, 0.020, 0.054)
    pad_size: tuple[float, float, float] = (0.004, 0.020, 0.018)
    stroke: float = 0.04
    masses: tuple[float, float, float] = (0.61, 0.05, 0.01)
    finger_friction: float = 1.0

    @property
    def mount_depth(self) -> float:
        """Distance from the body's centre back to its mounting face (m)."""
        return 0.5 * self.body_size[2]

    @property
    def tcp_offset(self) -> np.ndarray:
        """The TCP in the body's frame, shape (3,) (m)."""
        return np.array([0.0, 0.0, self.tcp_from_mount - self.mount_depth])

    @property
    def pad_centre(self) -> float:
        """z of the pads' centres above the fingers' base: on the TCP plane (m)."""
        return self.tcp_from_mount - self.body_size[2]


@dataclass(frozen=True)
class JawControl:
    """Parameters of the closing controller (SI units).

    Args:
        force_scale: grip force per finger per unit of the latent tau (N).
        max_force: the largest grip force (N): the Franka Hand's 140 N.
        close_speed: closing speed of each finger (m/s).
        hold_force: force of the position motors that hold the open fingers (N).
        stall_speed: a closing finger slower than this counts as stalled (m/s).
        min_phase_time: time the closing lasts at least before a stall can end it (s).
        closed_margin: a finger within this of its closed limit is closed (m).
        coupling_stiffness, coupling_damping: the coupling of the jaws during the hold
            (N/m, N s/m; module docstring).
    """

    force_scale: float = 1.75
    max_force: float = 140.0
    close_speed: float = 0.05
    hold_force: float = 20.0
    stall_speed: float = 0.002
    min_phase_time: float = 8.0 / 240.0
    closed_margin: float = 0.001
    coupling_stiffness: float = 1500.0
    coupling_damping: float = 5.0

    def __post_init__(self) -> None:
        if self.force_scale <= 0 or self.close_speed <= 0:
            raise ValueError(
                f"force_scale and close_speed must be positive, got {self.force_scale} and "
                f"{self.close_speed}"
            )

    def grip_force(self, tau: float) -> float:
        """F = min(force_scale tau, max_force), the force of each finger (N)."""
        return min(self.force_scale * float(tau), self.max_force)


def jaw_urdf(g: JawGeometry) -> str:
    """URDF text of the parallel jaw (module docstring); the base link is ``hand``."""
    m_body, m_finger, m_pad = g.masses
    t, w, length = g.finger_size
    pt, pw, ph = g.pad_size
    parts = ['<?xml version="1.0"?>\n<robot name="parallel_jaw">\n']
    parts.append(box_link("hand", m_body, g.body_size, (0.0, 0.0, 0.0), "0.85 0.85 0.87 1"))
    front = 0.5 * g.body_size[2]
    for jaw, side in zip(JAWS, (1.0, -1.0), strict=True):
        finger, pad = f"{jaw}_finger", f"{jaw}_pad"
        centre = (side * (pt + t / 2), 0.0, length / 2)
        parts.append(box_link(finger, m_finger, (t, w, length), centre, "0.3 0.3 0.32 1"))
        parts.append(
            joint(
                f"{jaw}_finger_joint",
                "prismatic",
                "hand",
                finger,
                (0.0, 0.0, front),
                axis=(side, 0, 0),
                limits=(0.0, g.stroke),
                effort=140.0,
                velocity=0.1,
            )
        )
        pad_centre = (side * pt / 2, 0.0, g.pad_centre)
        parts.append(box_link(pad, m_pad, (pt, pw, ph), pad_centre, "0.1 0.1 0.1 1"))
        parts.append(joint(f"{jaw}_pad_joint", "fixed", finger, pad, (0.0, 0.0, 0.0)))
    parts.append("</robot>\n")
    return "".join(parts)


class ParallelJawController:
    """Closes and holds the two jaws of one loaded body (module docstring).

    Args:
        client: pybullet client id.
        body: the body holding the jaws (the hand, or the arm carrying it).
        control: the controller's parameters.
        stroke: the fingers' travel (m).
        time_step: the physics time step (s).
    """

    def __init__(
        self,
        client: int,
        body: int,
        control: JawControl | None = None,
        stroke: float = 0.04,
        time_step: float = 1.0 / 240.0,
    ) -> None:
        self.client, self.body = client, body
        self.control = control or JawControl()
        self.stroke, self.time_step = float(stroke), float(time_step)
        names, links = {}, {}
        for j in range(pb.getNumJoints(body, physicsClientId=client)):
            info = pb.getJointInfo(body, j, physicsClientId=client)
            names[info[1].decode()] = j
            links[info[12].decode()] = j
        #: the prismatic joint of each jaw
        self.joints = tuple(names[f"{jaw}_finger_joint"] for jaw in JAWS)
        self.finger_of_link = {
            links[f"{jaw}_{part}"]: jaw for jaw in JAWS for part in ("finger", "pad")
        }
        self._links = {jaw: {i for i, j in self.finger_of_link.items() if j == jaw} for jaw in JAWS}
        self.force = 0.0
        self._reset_state()

    def _reset_state(self) -> None:
        self._closed = dict.fromkeys(JAWS, False)
        self._touched = dict.fromkeys(JAWS, False)
        self._steps = 0
        self._grip: list[float] = []

    def open_angles(self) -> dict[int, float]:
        """Joint index -> position (m) of the open jaws: d = stroke."""
        return dict.fromkeys(self.joints, self.stroke)

    def reset_open(self) -> None:
        """Teleport the jaws open and hold them there with position motors (no stepping)."""
        c = self.client
        for j in self.joints:
            pb.resetJointState(self.body, j, self.stroke, 0.0, physicsClientId=c)
        pb.setJointMotorControlArray(
            self.body, list(self.joints), pb.POSITION_CONTROL,
            targetPositions=[self.stroke] * 2, forces=[self.control.hold_force] * 2,
            physicsClientId=c,
        )  # fmt: skip
        self._reset_state()

    def start_closing(self, tau: float) -> None:
        """Drive both jaws closed at ``close_speed`` with the grip force of ``tau``."""
        self.force = self.control.grip_force(tau)
        pb.setJointMotorControlArray(
            self.body, list(self.joints), pb.VELOCITY_CONTROL,
            targetVelocities=[-self.control.close_speed] * 2, forces=[self.force] * 2,
            physicsClientId=self.client,
        )  # fmt: skip
        self._reset_state()

    def update(self, touching_links: set[int], steps: int) -> None:
        """Mark each jaw closed once it touches the object, stalls or reaches its limit."""
        cfg = self.control
        self._steps += steps
        states = pb.getJointStates(self.body, list(self.joints), physicsClientId=self.client)
        for jaw, (position, velocity, *_) in zip(JAWS, states, strict=True):
            touching = bool(touching_links & self._links[jaw])
            self._touched[jaw] |= touching
            stalled = (
                self._steps * self.time_step >= cfg.min_phase_time - 1e-9
                and abs(velocity) < cfg.stall_speed
            )
            if touching or stalled or position < cfg.closed_margin:
                self._closed[jaw] = True

    @property
    def done(self) -> bool:
        """Both jaws have closed (on the object, stalled, or at their limit)."""
        return all(self._closed.values())

    @property
    def missed(self) -> bool:
        """Both jaws reached their closed limit without touching the object."""
        positions = self.joint_angles()
        return bool(
            not any(self._touched.values()) and (positions < self.control.closed_margin).all()
        )

    def grip(self) -> None:
        """Switch to the hold: the velocity motors off, the grip force F as joint forces."""
        pb.setJointMotorControlArray(
            self.body, list(self.joints), pb.VELOCITY_CONTROL, forces=[0.0] * 2,
            physicsClientId=self.client,
        )  # fmt: skip
        self._grip = [self.force] * 2

    def apply_grip(self) -> None:
        """Apply the grip forces for the next step (Bullet clears them after every step):
        F on each jaw, and the coupling that keeps the jaws symmetric about the hand's axis,
        F_left - F = F - F_right = k (d_left - d_right) + c (v_left - v_right) (module
        docstring)."""
        if not self._grip:
            return
        cfg = self.control
        (d_l, v_l, *_), (d_r, v_r, *_) = pb.getJointStates(
            self.body, list(self.joints), physicsClientId=self.client
        )
        pull = cfg.coupling_stiffness * (d_l - d_r) + cfg.coupling_damping * (v_l - v_r)
        pb.setJointMotorControlArray(
            self.body, list(self.joints), pb.TORQUE_CONTROL,
            forces=[-(self.force + pull), -(self.force - pull)], physicsClientId=self.client,
        )  # fmt: skip

    def closing_poses(self, increments: tuple[int, ...]) -> list[list[tuple[int, float]]]:
        """Both jaws from open to closed in ``increments[0]`` equal steps."""
        steps = np.linspace(self.stroke, 0.0, int(increments[0]) + 1)[1:]
        return [[(j, float(d)) for j in self.joints] for d in steps]

    def joint_angles(self) -> np.ndarray:
        """Current positions d (m) of the two jaws, shape (2,)."""
        states = pb.getJointStates(self.body, list(self.joints), physicsClientId=self.client)
        return np.array([s[0] for s in states])


@dataclass(frozen=True)
class ParallelJaw(Hand):
    """The parallel jaw (module docstring).

    Args:
        geometry: its dimensions (default: the Franka Hand's).
        control: its closing controller's parameters.
    """

    geometry: JawGeometry = field(default_factory=JawGeometry)
    control: JawControl = field(default_factory=JawControl)

    name = "parallel_jaw"
    protocol = 1
    fingers = JAWS
    base_link = "hand"
    lattice = ((9, 6, 7), (-0.05, -0.03, -0.06), (0.05, 0.03, 0.015))
    object_sizes = ObjectSizes((0.03, 0.12), 0.075)
    tip_reach = 0.009

    def urdf(self) -> str:
        """The URDF of ``jaw_urdf``."""
        return jaw_urdf(self.geometry)

    @property
    def tcp_offset(self) -> np.ndarray:
        """The TCP between the pads, (0, 0, 0.0742) in the body's frame (m)."""
        return self.geometry.tcp_offset

    @property
    def mount_depth(self) -> float:
        """Half the body's depth (m)."""
        return self.geometry.mount_depth

    def controller(self, client: int, body: int, config=None) -> ParallelJawController:
        """The jaws' controller at the trial's time step."""
        step = 1.0 / 240.0 if config is None else config.time_step
        return ParallelJawController(client, body, self.control, self.geometry.stroke, step)

    def open_joint_angles(self) -> dict[str, float]:
        """Both jaws open, d = stroke."""
        return {f"{jaw}_finger_joint": self.geometry.stroke for jaw in JAWS}

    def prior_modes(self) -> np.ndarray:
        """The 12 approach modes that close along a horizontal axis of S, (12, 4)."""
        modes = approach_modes(4)
        return modes[np.abs(closing_axes(modes)[:, 2]) < 0.5]

    def trial_settings(self, config) -> dict:
        """The trial's fields but the Robotiq's controller (``TrialConfig.controller``)."""
        settings = asdict(config)
        settings.pop("controller", None)
        return settings

    def digest_content(self) -> dict:
        """Its dimensions, its controller's parameters and its URDF."""
        return {
            "hand": asdict(self.geometry),
            "control": asdict(self.control),
            "urdf": self.urdf(),
        }
