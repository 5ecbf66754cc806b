"""A Robotiq 3-finger gripper written from its published dimensions, as a URDF produced by code.

Kinematics (11 revolute joints, as the public Robotiq description; no mimic joints, because
the real hand is underactuated by 4 actuators, see ``controller.py``):

    palm -- palm_finger_1_joint (scissor) -- finger_1_link_0 -- finger_1_joint_1 -- link_1
         -- finger_1_joint_2 -- link_2 -- finger_1_joint_3 -- link_3           (and finger_2)
    palm -- (fixed) -- finger_middle_link_0 -- finger_middle_joint_1 -- ... -- link_3

Limits: joint_1 in [0.0495, 1.2218], joint_2 in [0, 1.5708], joint_3 in [-1.2217, -0.0523],
scissor joints in [-0.19, 0.19] rad. Every finger joint closes the finger as it moves away
from its open limit (joint_1 and joint_2 upwards, joint_3 downwards).

Frames. The URDF base link is the palm, with its origin at the centre of the palm box and its
axes parallel to the tool centre point (TCP) frame E, which is the frame a grasp h = (x, q)
places in the world S:

* TCP +z is the **approach axis** (``APPROACH_AXIS``), pointing from the palm into the object;
  the fingers stretch along +z when open.
* The middle finger sits on the TCP's **-x** side (at x = -0.0455 m) and closes towards +x;
  fingers 1 and 2 sit on the **+x** side (x = +0.0455 m, y = +0.036 m and -0.036 m, 72 mm
  apart) and close towards -x. The fingers therefore close along the TCP x axis, and the y
  axis runs between fingers 1 and 2.
* The TCP lies on the palm's axis at the **tips of the open fingers**, 0.160 m in front of the
  knuckle plane (the open fingertips reach 7 mm beyond it). The public description's tool
  point (0.0875 m in front of its palm origin, 0.0661 m in front of the knuckles) is an
  enveloping-grasp point deep in the hand: there, a grasp h whose position lies in the
  object's box (the paper's position prior) puts the open fingertips 0.10 m beyond x, into the
  table for every object less than about 10 cm tall (measured on the train split: 0.6% of the
  paper's prior draws leave the hand clear of the scene along the approach; 1% with the TCP at
  the distal pads, 4% at the fingertips). At the fingertips, h is the fingertip grasp a
  3-finger hand uses on small objects on a table, and the position prior covers grasps that
  can work. This model's palm origin is the centre of the palm box, 0.0525 m behind the palm
  face, so ``HandGeometry().tcp_offset`` = (0, 0, 0.2125) in the palm frame.
* Relative to the public description's palm frame (approach along its +y, fingers 1 and 2 at
  its x = -0.0455, middle finger at x = +0.0455): TCP x = -x, TCP y = z, TCP z = y.

Open pose: joint_1 at its open limit leaves the proximal phalanx tilted outwards by
``open_tilt`` = 0.35 rad, joint_2 and joint_3 at their open limits; the fingers reach
7 mm beyond the TCP along the approach (0.101 m beyond the public tool point).
Phalanges (proximal, middle, distal): 57, 39 and 56 mm long, 31 mm wide, 22 mm thick.

A top-down grasp (``top_down_quaternion``) points the approach axis along -z of S.

Collision shapes are boxes (fast in Bullet); masses follow the real hand (palm 1.3 kg, links
0.05 / 0.15 / 0.15 / 0.05 kg) with box inertias I = m (b^2 + c^2) / 12.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simulators.grasping.hand.urdf import box_link, cached_urdf, joint

__all__ = ["FINGERS", "HandGeometry", "JOINT_LIMITS", "hand_urdf", "write_hand_urdf"]

#: Finger names, in the order the controller and the joint tables use.
FINGERS = ("finger_1", "finger_2", "finger_middle")

#: Joint limits (lower, upper) in rad, from the public Robotiq description.
JOINT_LIMITS = {
    "joint_1": (0.0495, 1.2218),
    "joint_2": (0.0, 1.5708),
    "joint_3": (-1.2217, -0.0523),
    "scissor": (-0.19, 0.19),
}


@dataclass(frozen=True)
class HandGeometry:
    """Dimensions of the hand model in metres, kilograms and radians (defaults: the real hand).

    Args:
        palm_size: palm box (x, y, z) extents in the TCP axes; z is the depth along the approach.
        finger_x: |x| of the knuckles; fingers 1/2 at +x, the middle finger at -x.
        finger_y: |y| of fingers 1 and 2 (72 mm apart).
        knuckle_height: length of link_0 along the approach, from the palm face to joint_1.
        tcp_from_knuckle: distance along the approach from the palm face (knuckle base) to the
            TCP: the tips of the open fingers (module docstring).
        link_lengths: proximal, middle and distal phalanx lengths.
        finger_width: phalanx width (along the joint axes).
        finger_thickness: phalanx thickness (along the closing direction).
        open_tilt: outward tilt of the proximal phalanx at joint_1's open limit (the open
            fingers splay like the real ones; the fingertips' inner faces are then about
            0.17 m apart, so that objects of up to about 0.15 m fit between them).
        masses: palm and link_0..link_3 masses.
        finger_friction: lateral friction of the phalanges (Bullet multiplies the coefficients
            of the two bodies, so the object's mu is the effective finger-object friction).
        link_inertia: inertia added about each axis of every phalanx (kg m^2), the reflected
            inertia of the finger's drive (motor and gearing), which Bullet's joints lack.
    """

    palm_size: tuple[float, float, float] = (0.133, 0.130, 0.105)
    finger_x: float = 0.0455
    finger_y: float = 0.036
    knuckle_height: float = 0.020
    tcp_from_knuckle: float = 0.160
    link_lengths: tuple[float, float, float] = (0.057, 0.039, 0.056)
    finger_width: float = 0.031
    finger_thickness: float = 0.022
    open_tilt: float = 0.35
    masses: tuple[float, float, float, float, float] = (1.3, 0.05, 0.15, 0.15, 0.05)
    finger_friction: float = 1.0
    link_inertia: float = 0.0

    @property
    def palm_face(self) -> float:
        """z of the palm's front face in the palm frame (m)."""
        return 0.5 * self.palm_size[2]

    @property
    def tcp_offset(self) -> np.ndarray:
        """TCP position in the palm (base link) frame, shape (3,)."""
        return np.array([0.0, 0.0, self.palm_face + self.tcp_from_knuckle])

    def finger_base(self, finger: str) -> tuple[np.ndarray, float]:
        """Knuckle position in the palm frame (3,) and the finger frame's yaw about z.

        The finger frame has z along the approach and x along the finger's closing direction.
        """
        z = self.palm_face
        if finger == "finger_1":
            return np.array([self.finger_x, self.finger_y, z]), np.pi
        if finger == "finger_2":
            return np.array([self.finger_x, -self.finger_y, z]), np.pi
        if finger == "finger_middle":
            return np.array([-self.finger_x, 0.0, z]), 0.0
        raise ValueError(f"finger must be one of {FINGERS}, got {finger!r}")


def hand_urdf(geometry: HandGeometry | None = None) -> str:
    """URDF text of the hand (palm + 3 fingers x 4 links, 11 revolute joints).

    Args:
        geometry: dimensions; defaults to the real hand's.

    Returns:
        the URDF as a string; the base link is ``palm``.
    """
    g = geometry or HandGeometry()
    m_palm, m0, m1, m2, m3 = g.masses
    w, t = g.finger_width, g.finger_thickness
    parts = ['<?xml version="1.0"?>\n<robot name="robotiq_3f">\n']
    parts.append(box_link("palm", m_palm, g.palm_size, (0.0, 0.0, 0.0), "0.35 0.35 0.38 1"))
    for finger in FINGERS:
        base, yaw = g.finger_base(finger)
        link0 = f"{finger}_link_0"
        knuckle = (t, w, g.knuckle_height)
        parts.append(box_link(link0, m0, knuckle, (0.0, 0.0, g.knuckle_height / 2)))
        if finger == "finger_middle":
            parts.append(
                joint("palm_finger_middle_joint", "fixed", "palm", link0, base, (0.0, 0.0, yaw))
            )
        else:
            # Positive scissor angle turns the finger's closing direction towards the other
            # finger of the pair (local +z for finger 1, -z for finger 2).
            axis = (0, 0, 1) if finger == "finger_1" else (0, 0, -1)
            parts.append(
                joint(
                    f"palm_{finger}_joint",
                    "revolute",
                    "palm",
                    link0,
                    base,
                    (0.0, 0.0, yaw),
                    axis,
                    JOINT_LIMITS["scissor"],
                )
            )
        parent = link0
        # joint_1's zero is rotated so that its open limit leaves the proximal phalanx tilted
        # outwards by open_tilt: rotation about +y by a positive angle moves +z towards +x
        # (the closing direction).
        offsets = [
            (0.0, 0.0, g.knuckle_height),
            (0.0, 0.0, g.link_lengths[0]),
            (0.0, 0.0, g.link_lengths[1]),
        ]
        rpys = [
            (0.0, -(JOINT_LIMITS["joint_1"][0] + g.open_tilt), 0.0),
            (0.0, 0.0, 0.0),
            (0.0, 0.0, 0.0),
        ]
        axes = [(0, 1, 0), (0, 1, 0), (0, -1, 0)]
        for k in range(3):
            child = f"{finger}_link_{k + 1}"
            length = g.link_lengths[k]
            parts.append(
                box_link(
                    child,
                    (m1, m2, m3)[k],
                    (t, w, length),
                    (0.0, 0.0, length / 2),
                    ("0.15 0.15 0.16 1", "0.25 0.25 0.27 1", "0.15 0.15 0.16 1")[k],
                    g.link_inertia,
                )
            )
            parts.append(
                joint(
                    f"{finger}_joint_{k + 1}",
                    "revolute",
                    parent,
                    child,
                    offsets[k],
                    rpys[k],
                    axes[k],
                    JOINT_LIMITS[f"joint_{k + 1}"],
                )
            )
            parent = child
    parts.append("</robot>\n")
    return "".join(parts)


def write_hand_urdf(geometry: HandGeometry | None = None, directory: str | None = None) -> str:
    """Write the hand's URDF (:func:`cached_urdf`) and return its path."""
    return cached_urdf(hand_urdf(geometry), "robotiq_3f", directory)
