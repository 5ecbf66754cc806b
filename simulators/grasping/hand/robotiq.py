"""The Robotiq 3-finger hand behind the hand interface (``base.Hand``).

Its model is :mod:`~simulators.grasping.hand.model` (palm and three fingers of four box links,
11 revolute joints, from the published dimensions), its closing controller the underactuated
state machine of :mod:`~simulators.grasping.hand.controller` (parameters
``TrialConfig.controller``). What the rest of the pipeline asks of it:

- TCP at the open fingertips, 0.2125 m in front of the palm's centre; the palm's back face,
  which the UR5's coupling holds, 0.0525 m behind it;
- the open hand of the clearance check: every finger joint at its open limit, the scissor
  joints at 0 (the basic mode);
- the paper's 20 prior modes: one top-down and four side approaches, each at four rotations
  by j pi/2 about the approach axis (``frames.approach_modes``);
- a hand-view lattice of 11 x 8 x 11 points over the grasp region: x in [-6.25, 6.25] cm across
  the closing axis (the open fingers stand at about +-5 cm), y in [-4.5, 4.5] cm between
  fingers 1 and 2, z from 11 cm behind the fingertips to 1.5 cm beyond them, 1.25-1.3 cm
  apart (``benchmarks/network_variants.py``: on held-out scenes it ranks grasps better than
  6 x 4 x 6 points, 2.5-3 cm apart, and as well as 16 x 12 x 16);
- the sizes it holds: longest side 3 to 12 cm, shortest at most 9 cm (the open fingertips are
  16.8 cm apart; the procedural object sets are fitted to this range);
- its trial's numerics: 1/480 s and 150 solver iterations, the cheapest setting of its
  convergence study (``benchmarks/trial_convergence.py``) whose labels agree with the refined
  reference (1/960 s, 150 iterations) within 2 points of the reference's own agreement with its
  refinement, on prior draws and on planned grasps (91.5% / 93.5% on 520 pairs; 60 iterations
  gave 86.2% / 90.8%).

Its trial version digests the ``TrialConfig``, the ``HandGeometry`` and the URDF, as it did
before the interface existed: "robotiq_3f/<TRIAL_PROTOCOL>-<digest>".
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from simulators.grasping.hand.base import Hand, HandControl, ObjectSizes
from simulators.grasping.hand.controller import ControllerConfig, HandController
from simulators.grasping.hand.frames import approach_modes
from simulators.grasping.hand.model import FINGERS, JOINT_LIMITS, HandGeometry, hand_urdf
from simulators.grasping.hand.protocol import TRIAL_PROTOCOL

__all__ = ["Robotiq3F"]


@dataclass(frozen=True)
class Robotiq3F(Hand):
    """The Robotiq 3F (module docstring).

    Args:
        geometry: its dimensions (default: the real hand's).
    """

    geometry: HandGeometry = field(default_factory=HandGeometry)

    name = "robotiq_3f"
    protocol = TRIAL_PROTOCOL
    fingers = FINGERS
    base_link = "palm"
    lattice = ((11, 8, 11), (-0.0625, -0.045, -0.11), (0.0625, 0.045, 0.015))
    object_sizes = ObjectSizes((0.03, 0.12), 0.09)
    trial_numerics = (1.0 / 480.0, 150)

    def urdf(self) -> str:
        """The URDF of ``model.hand_urdf``."""
        return hand_urdf(self.geometry)

    @property
    def tcp_offset(self) -> np.ndarray:
        """(0, 0, palm_face + tcp_from_knuckle) in the palm frame (m)."""
        return self.geometry.tcp_offset

    @property
    def mount_depth(self) -> float:
        """Half the palm's depth: its back face is held by the coupling (m)."""
        return self.geometry.palm_face

    def controller(self, client: int, body: int, config=None) -> HandControl:
        """The underactuated controller (``controller.HandController``) with the trial's
        ``controller`` parameters and time step."""
        if config is None:
            return HandController(client, body, ControllerConfig())
        return HandController(client, body, config.controller, config.time_step)

    def open_joint_angles(self) -> dict[str, float]:
        """Finger joints at their open limits, the scissor joints of fingers 1 and 2 at 0."""
        angles = {"palm_finger_1_joint": 0.0, "palm_finger_2_joint": 0.0}
        limits = (JOINT_LIMITS["joint_1"], JOINT_LIMITS["joint_2"], JOINT_LIMITS["joint_3"])
        opened = (limits[0][0], limits[1][0], limits[2][1])
        for finger in FINGERS:
            for k, value in enumerate(opened):
                angles[f"{finger}_joint_{k + 1}"] = value
        return angles

    def prior_modes(self) -> np.ndarray:
        """The paper's 20 modes (module docstring), (20, 4)."""
        return approach_modes(4)
