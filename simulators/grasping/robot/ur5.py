r"""A UR5 arm written from its public kinematics, with the hand and a camera on its flange.

**Kinematics** (Universal Robots' published standard Denavit-Hartenberg parameters of the UR5).
Frame i follows from frame i - 1 by

    T_{i-1,i}(theta_i) = R_z(theta_i) T_z(d_i) T_x(a_i) R_x(alpha_i),

    i        1         2        3         4        5         6
    a_i      0      -0.425  -0.39225      0        0         0       (m)
    d_i  0.089159      0        0      0.10915  0.09465   0.0823     (m)
    alpha_i  pi/2      0        0       pi/2    -pi/2       0

so that the flange frame F = T_01 ... T_56 (z out of the tool flange). The joints turn in
[-2 pi, 2 pi] as on the real arm (with one turn only, a wrist passing through +-pi along a
Cartesian approach would have to unwind), the elbow in [-pi, pi] (as in Universal Robots'
own description: past +-pi the forearm folds through the upper arm). Velocity limits: pi
rad/s on every joint (180 deg/s, the UR5's data sheet); link masses 3.7, 8.393, 2.275, 1.219,
1.219, 0.1879 kg.

**URDF.** Link ``ur5_link_i`` is frame i - 1 turned by theta_i about its z axis, so joint i has
the fixed part T_z(d_{i-1}) T_x(a_{i-1}) R_x(alpha_{i-1}) of the previous row as its origin and
z as its axis; ``flange`` closes the chain. Collision and visual shapes are cylinders and
boxes: the housings of the joints and the two long links, the latter offset along the
shoulder axis as on the real arm (upper arm 0.13585 m, forearm 0.13585 - 0.1197 m; DH folds
these offsets into d_4).

**Tool.** A coupling of length ``coupling_length`` (0.03 m, a cylinder of radius 0.0375 m)
joins the flange to the hand's mounting face; the hand's axes are the flange's (approach =
flange z), so the hand's base frame P = F T_z(coupling_length + ``Hand.mount_depth``) and the
TCP frame E = P T_z(tcp_offset_z), i.e. E = F T_z(L_tool) (``UR5Config.tool_length``; for the
Robotiq 3F L_tool = 0.03 + 0.0525 + 0.2125 = 0.295 m). Either hand rides on the same coupling;
its joints are kept (the arm body's hand is set open). The camera
(a D435-sized box, 90 x 25 x 25 mm) is bolted to the coupling on the flange's -y side: camera
frame C (OpenCV: z forward) = F T(camera_offset) with the axes of F, camera_offset = (0,
-0.095, 0.05) m, so the camera looks along the approach axis beside the hand.

**Base.** The robot stands on a pedestal beside the table: its base (DH frame 0, z up) is at
``base_position`` = (-0.40, 0, 0.15) m in S, 0.10 m beyond the table's edge (x = -0.30 m) and
0.15 m above the table top, turned by ``base_yaw`` = pi so that the arm's reach (the UR5's
links point along -x of frame 0) faces the table. The positions beside the table measured by
``benchmarks/arm_planning.py`` reach 83-88 % of the prior's draws, this one 87 % (the
differences are about the noise of 200 draws); no base reaches the approaches from the
table's far side (the flange sits d + L_tool, about 0.5 m, behind h at the pre-grasp). The
home configuration holds the TCP 0.5 m above the table's near edge, the tool pointing down.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simulators.grasping.hand.base import Hand
from simulators.grasping.hand.hands import as_hand
from simulators.grasping.hand.urdf import cached_urdf

__all__ = [
    "DH_A",
    "DH_D",
    "DH_ALPHA",
    "ARM_JOINTS",
    "UR5Config",
    "dh_transform",
    "forward_kinematics",
    "link_frames",
    "ur5_urdf",
    "write_ur5_urdf",
]

#: Standard DH parameters of the UR5 (module docstring).
DH_A = (0.0, -0.425, -0.39225, 0.0, 0.0, 0.0)
DH_D = (0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823)
DH_ALPHA = (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0)

#: Names of the six arm joints, base to wrist.
ARM_JOINTS = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)
_MASSES = (3.7, 8.393, 2.275, 1.219, 1.219, 0.1879)


@dataclass(frozen=True)
class UR5Config:
    """Where the arm stands and what it carries (SI units; defaults documented above).

    Args:
        base_position: the base (DH frame 0) in S.
        base_yaw: the base's rotation about z of S.
        home: the home configuration (rad): the arm raised above the table's near edge, the
            tool pointing down.
        joint_limits: (lower, upper) per joint (rad).
        velocity_limits: maximum joint speeds (rad/s).
        coupling_length: flange to the hand's mounting face (m).
        camera_offset: camera centre in the flange frame (m).
        camera_size: the camera box (m).
        max_joint_force: force of the position controllers (N m).
    """

    base_position: tuple[float, float, float] = (-0.40, 0.0, 0.15)
    base_yaw: float = np.pi
    home: tuple[float, ...] = (-0.58, -2.09, 1.33, -0.81, -1.571, 0.0)
    joint_limits: tuple[tuple[float, float], ...] = (
        (-2 * np.pi, 2 * np.pi),
        (-2 * np.pi, 2 * np.pi),
        (-np.pi, np.pi),
        (-2 * np.pi, 2 * np.pi),
        (-2 * np.pi, 2 * np.pi),
        (-2 * np.pi, 2 * np.pi),
    )
    velocity_limits: tuple[float, ...] = (np.pi,) * 6
    coupling_length: float = 0.03
    camera_offset: tuple[float, float, float] = (0.0, -0.095, 0.05)
    camera_size: tuple[float, float, float] = (0.09, 0.025, 0.025)
    max_joint_force: float = 300.0

    def __post_init__(self) -> None:
        if len(self.home) != 6 or len(self.joint_limits) != 6 or len(self.velocity_limits) != 6:
            raise ValueError("UR5Config: home, joint_limits and velocity_limits need 6 entries")
        for q, (lo, hi) in zip(self.home, self.joint_limits, strict=True):
            if not lo <= q <= hi:
                raise ValueError(f"UR5Config: home {self.home} is outside the joint limits")
        if not all(np.isfinite(v) and v > 0 for v in self.velocity_limits):
            raise ValueError(
                f"UR5Config: velocity limits must be finite and > 0, got {self.velocity_limits}"
            )
        if len(self.base_position) != 3 or not np.all(np.isfinite(self.base_position)):
            raise ValueError(
                f"UR5Config: base_position must be 3 finite numbers, got {self.base_position}"
            )

    def base_matrix(self) -> np.ndarray:
        """(4, 4) pose of the base frame in S."""
        c, s = np.cos(self.base_yaw), np.sin(self.base_yaw)
        T = np.eye(4)
        T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
        T[:3, 3] = self.base_position
        return T

    def tool_length(self, hand: Hand | str | None = None) -> float:
        """Distance from the flange to the TCP along the approach axis (m)."""
        hand = as_hand(hand)
        return self.coupling_length + hand.mount_depth + float(hand.tcp_offset[2])

    def flange_to_hand(self, hand: Hand | str | None = None) -> np.ndarray:
        """(4, 4) pose of the hand's base link in the flange frame."""
        hand = as_hand(hand)
        T = np.eye(4)
        T[2, 3] = self.coupling_length + hand.mount_depth
        return T

    def flange_to_camera(self) -> np.ndarray:
        """(4, 4) hand-eye transform: the camera frame (OpenCV axes) in the flange frame."""
        T = np.eye(4)
        T[:3, 3] = self.camera_offset
        return T


def dh_transform(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    """(4, 4) R_z(theta) T_z(d) T_x(a) R_x(alpha)."""
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def link_frames(q, config: UR5Config | None = None) -> np.ndarray:
    """World poses of the URDF frames along the chain, batched.

    Frame 0 is the base, frame i (1..6) the link ``ur5_link_i`` (DH frame i - 1 turned by
    theta_i), frame 7 the flange.

    Args:
        q: joint angles, shape (..., 6).

    Returns:
        (..., 8, 4, 4) float64.
    """
    config = config or UR5Config()
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (6,):
        raise ValueError(f"q must have shape (..., 6), got {q.shape}")
    batch = q.shape[:-1]
    out = np.empty((*batch, 8, 4, 4))
    T = np.broadcast_to(config.base_matrix(), (*batch, 4, 4))
    out[..., 0, :, :] = T
    for i in range(6):
        c, s = np.cos(q[..., i]), np.sin(q[..., i])
        Rz = np.zeros((*batch, 4, 4))
        Rz[..., 0, 0], Rz[..., 0, 1], Rz[..., 1, 0], Rz[..., 1, 1] = c, -s, s, c
        Rz[..., 2, 2] = Rz[..., 3, 3] = 1.0
        T = T @ Rz
        out[..., i + 1, :, :] = T
        T = T @ dh_transform(0.0, DH_D[i], DH_A[i], DH_ALPHA[i])
    out[..., 7, :, :] = T
    return out


def forward_kinematics(q, config: UR5Config | None = None) -> np.ndarray:
    """Flange pose in S, (4, 4), of the joint angles q (6,) from the DH table (no pybullet)."""
    config = config or UR5Config()
    q = np.asarray(q, dtype=float)
    if q.shape != (6,):
        raise ValueError(f"q must have shape (6,), got {q.shape}")
    T = config.base_matrix()
    for i in range(6):
        T = T @ dh_transform(q[i], DH_D[i], DH_A[i], DH_ALPHA[i])
    return T


# ------------------------------------------------------------------------------------ URDF
def _fmt(values) -> str:
    return " ".join(f"{float(v):.6f}" for v in values)


def _geometry(shape: tuple) -> str:
    if shape[0] == "cylinder":
        return f'<cylinder radius="{shape[1]:.4f}" length="{shape[2]:.4f}"/>'
    return f'<box size="{_fmt(shape[1])}"/>'


def _shapes_link(name: str, mass: float, shapes: list, rgba: str) -> str:
    """A link with several (shape, xyz, rpy) parts, each both visual and collision."""
    com = np.mean([s[1] for s in shapes], axis=0)
    i = max(mass * 0.01, 1e-4)
    s = f'  <link name="{name}">\n'
    s += (
        f'    <inertial><origin xyz="{_fmt(com)}"/><mass value="{mass}"/>'
        f'<inertia ixx="{i:.4e}" ixy="0" ixz="0" iyy="{i:.4e}" iyz="0" izz="{i:.4e}"/>'
        "</inertial>\n"
    )
    for shape, xyz, rpy in shapes:
        origin = f'<origin xyz="{_fmt(xyz)}" rpy="{_fmt(rpy)}"/>'
        s += (
            f"    <visual>{origin}<geometry>{_geometry(shape)}</geometry>"
            f'<material name="{name}_c"><color rgba="{rgba}"/></material></visual>\n'
        )
        s += f"    <collision>{origin}<geometry>{_geometry(shape)}</geometry></collision>\n"
    return s + "  </link>\n"


def _fixed(name: str, parent: str, child: str, xyz, rpy=(0.0, 0.0, 0.0)) -> str:
    return (
        f'  <joint name="{name}" type="fixed"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="{_fmt(xyz)}" rpy="{_fmt(rpy)}"/></joint>\n'
    )


_X = (0.0, np.pi / 2, 0.0)  # ... onto x
_Z = (0.0, 0.0, 0.0)


def link_shapes() -> list[list]:
    """Primitive shapes of the base and the six links, in each link's frame (module docstring).

    Returns:
        7 lists (base, link 1..6) of (("cylinder", radius, length) | ("box", size), xyz, rpy).
    """
    upper, fore = 0.13585, 0.13585 - 0.1197
    return [
        [(("cylinder", 0.075, 0.06), (0.0, 0.0, 0.03), _Z)],
        [(("cylinder", 0.06, 0.14), (0.0, 0.0, DH_D[0]), _Z)],
        [
            (("cylinder", 0.06, 0.14), (0.0, 0.0, upper), _Z),
            (("cylinder", 0.05, 0.36), (DH_A[1] / 2, 0.0, upper), _X),
            (("cylinder", 0.05, 0.12), (DH_A[1], 0.0, upper), _Z),
        ],
        [
            (("cylinder", 0.04, 0.34), (DH_A[2] / 2 - 0.01, 0.0, fore), _X),
            (("cylinder", 0.045, 0.09), (DH_A[2], 0.0, 0.06), _Z),
        ],
        [(("cylinder", 0.045, 0.11), (0.0, 0.0, DH_D[3]), _Z)],
        [(("cylinder", 0.045, 0.11), (0.0, 0.0, DH_D[4]), _Z)],
        [(("cylinder", 0.0375, 0.04), (0.0, 0.0, DH_D[5] - 0.02), _Z)],
    ]


def _hand_body(hand: Hand) -> str:
    """The links and joints of the hand's URDF, without the enclosing <robot> element."""
    text = hand.urdf()
    start = text.index("<link")
    end = text.rindex("</robot>")
    return text[start:end]


def ur5_urdf(config: UR5Config | None = None, hand: Hand | str | None = None) -> str:
    """URDF text of the arm with the coupling, the camera, the hand and a ``tcp`` link.

    Args:
        config: the arm (only its coupling and camera matter here; the base pose is applied
            when the body is loaded).
        hand: the hand (``hand.base.Hand`` or its name); None leaves the hand off (links
            ``flange``, ``coupling``, ``camera`` and ``tcp`` remain; the TCP is then where the
            default hand's would be).

    Returns:
        the URDF as a string; the base link is ``ur5_base``.
    """
    cfg = config or UR5Config()
    shapes = link_shapes()
    grey, blue = "0.7 0.72 0.75 1", "0.25 0.45 0.75 1"
    parts = ['<?xml version="1.0"?>\n<robot name="ur5">\n']
    parts.append(_shapes_link("ur5_base", 4.0, shapes[0], grey))
    parent = "ur5_base"
    for i in range(6):
        link = f"ur5_link_{i + 1}"
        parts.append(_shapes_link(link, _MASSES[i], shapes[i + 1], blue if i % 2 else grey))
        xyz = (DH_A[i - 1], 0.0, DH_D[i - 1]) if i else (0.0, 0.0, 0.0)
        rpy = (DH_ALPHA[i - 1], 0.0, 0.0) if i else (0.0, 0.0, 0.0)
        lo, hi = cfg.joint_limits[i]
        parts.append(
            f'  <joint name="{ARM_JOINTS[i]}" type="revolute"><parent link="{parent}"/>'
            f'<child link="{link}"/><origin xyz="{_fmt(xyz)}" rpy="{_fmt(rpy)}"/>'
            f'<axis xyz="0 0 1"/><limit lower="{lo}" upper="{hi}" effort="{cfg.max_joint_force}"'
            f' velocity="{cfg.velocity_limits[i]}"/><dynamics damping="0.5"/></joint>\n'
        )
        parent = link
    parts.append(
        '  <link name="flange"><inertial><mass value="0.01"/><inertia ixx="1e-6" ixy="0" '
        'ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial></link>\n'
    )
    parts.append(_fixed("flange_joint", "ur5_link_6", "flange", (0.0, 0.0, DH_D[5])))
    L = cfg.coupling_length
    parts.append(
        _shapes_link("coupling", 0.1, [(("cylinder", 0.0375, L), (0.0, 0.0, L / 2), _Z)], grey)
    )
    parts.append(_fixed("coupling_joint", "flange", "coupling", (0.0, 0.0, 0.0)))
    parts.append(
        _shapes_link("camera", 0.07, [(("box", cfg.camera_size), (0.0, 0.0, 0.0), _Z)], grey)
    )
    parts.append(_fixed("camera_joint", "flange", "camera", cfg.camera_offset))
    g = as_hand(hand)
    parts.append(
        '  <link name="tcp"><inertial><mass value="0.001"/><inertia ixx="1e-8" ixy="0" '
        'ixz="0" iyy="1e-8" iyz="0" izz="1e-8"/></inertial></link>\n'
    )
    if hand is not None:
        parts.append(_hand_body(g))
        parts.append(_fixed("hand_joint", "flange", g.base_link, (0.0, 0.0, L + g.mount_depth)))
        parts.append(_fixed("tcp_joint", g.base_link, "tcp", g.tcp_offset))
    else:
        parts.append(_fixed("tcp_joint", "flange", "tcp", (0.0, 0.0, cfg.tool_length(g))))
    parts.append("</robot>\n")
    return "".join(parts)


def write_ur5_urdf(
    config: UR5Config | None = None, hand: Hand | str | None = None, directory: str | None = None
) -> str:
    """Write ``ur5_urdf(config, hand)`` (``hand.model.cached_urdf``) and return the path."""
    return cached_urdf(ur5_urdf(config, hand), "ur5", directory)
