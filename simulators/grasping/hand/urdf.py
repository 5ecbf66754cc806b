"""URDF text written by code: box links with their inertias, joints, and a file cache.

A hand's model is a URDF string built from its published dimensions with these pieces
(collision shapes are boxes, fast in Bullet), so that its digest can name the trial
(``version.trial_version``). A box of mass m and sides (a, b, c) has the inertia
diag(m (b^2 + c^2), m (a^2 + c^2), m (a^2 + b^2)) / 12 about its centre.
"""

from __future__ import annotations

import hashlib
import os
import tempfile

from sbi_manifold.utils.io import atomic_write_text

__all__ = ["box_inertia", "box_link", "joint", "cached_urdf"]


def box_inertia(
    mass: float, size: tuple[float, float, float], extra: float = 0.0
) -> tuple[float, float, float]:
    """(I_xx, I_yy, I_zz) in kg m^2 of a box of ``mass`` (kg) and sides ``size`` (m), plus
    ``extra`` about each axis."""
    a, b, c = size
    return (
        mass * (b * b + c * c) / 12 + extra,
        mass * (a * a + c * c) / 12 + extra,
        mass * (a * a + b * b) / 12 + extra,
    )


def box_link(
    name: str,
    mass: float,
    size: tuple[float, float, float],
    centre: tuple[float, float, float],
    rgba: str = "0.2 0.2 0.22 1",
    extra_inertia: float = 0.0,
) -> str:
    """A ``<link>`` with one box (visual and collision) of sides ``size`` centred at
    ``centre`` in the link frame, its inertia that of the solid box (``box_inertia``)."""
    ixx, iyy, izz = box_inertia(mass, size, extra_inertia)
    xyz = " ".join(f"{v:.6f}" for v in centre)
    box = " ".join(f"{v:.6f}" for v in size)
    return (
        f'  <link name="{name}">\n'
        f'    <inertial><origin xyz="{xyz}"/><mass value="{mass}"/>'
        f'<inertia ixx="{ixx:.3e}" ixy="0" ixz="0" iyy="{iyy:.3e}" iyz="0" izz="{izz:.3e}"/>'
        f"</inertial>\n"
        f'    <visual><origin xyz="{xyz}"/><geometry><box size="{box}"/></geometry>'
        f'<material name="{name}_colour"><color rgba="{rgba}"/></material></visual>\n'
        f'    <collision><origin xyz="{xyz}"/><geometry><box size="{box}"/></geometry>'
        f"</collision>\n"
        f"  </link>\n"
    )


def joint(
    name: str,
    kind: str,
    parent: str,
    child: str,
    xyz,
    rpy=(0.0, 0.0, 0.0),
    axis=None,
    limits: tuple[float, float] | None = None,
    effort: float = 100.0,
    velocity: float = 3.0,
) -> str:
    """A ``<joint>`` of ``kind`` ("fixed", "revolute", "prismatic") from ``parent`` to
    ``child`` at ``xyz`` (m) and ``rpy`` (rad), with its axis and (lower, upper) limits."""
    s = f'  <joint name="{name}" type="{kind}">\n'
    s += f'    <parent link="{parent}"/><child link="{child}"/>\n'
    s += '    <origin xyz="{}" rpy="{}"/>\n'.format(
        " ".join(f"{v:.6f}" for v in xyz), " ".join(f"{v:.6f}" for v in rpy)
    )
    if axis is not None:
        s += '    <axis xyz="{}"/>\n'.format(" ".join(f"{v:g}" for v in axis))
    if limits is not None:
        s += (
            f'    <limit lower="{limits[0]}" upper="{limits[1]}" effort="{effort}" '
            f'velocity="{velocity}"/>\n'
        )
    s += "  </joint>\n"
    return s


def cached_urdf(text: str, name: str, directory: str | None = None) -> str:
    """Write URDF ``text`` once to ``directory/<name>_<hash>.urdf`` and return the path.

    The file name carries a hash of the text, so different models never overwrite each other
    and the same model is written once (atomically: a reader never sees a partial file).

    Args:
        text: the URDF.
        name: the file name's prefix (e.g. ``"robotiq_3f"``).
        directory: the folder (default: a per-user temporary folder).
    """
    digest = hashlib.sha1(text.encode()).hexdigest()[:12]
    directory = directory or os.path.join(tempfile.gettempdir(), "sbi_manifold_urdf")
    os.makedirs(directory, exist_ok=True)
    path = os.path.join(directory, f"{name}_{digest}.urdf")
    if not os.path.exists(path):
        atomic_write_text(path, text)
    return path
