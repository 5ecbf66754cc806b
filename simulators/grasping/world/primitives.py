"""Point sets of convex primitives (box, cylinder, sphere, capsule), in metres.

Each function returns the points whose convex hull is the primitive: procedural objects are built
from them, and URDF ``<box>``, ``<cylinder>`` and ``<sphere>`` geometries are read through them.
Curved surfaces are polyhedra: a cylinder of n sides and radius r has volume
(n / 2) r^2 sin(2 pi / n) h; spheres and capsules use latitude rings offset from the poles, so
that they stand on a small flat face instead of a vertex.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CYLINDER_SIDES", "box_points", "cylinder_points", "sphere_points", "capsule_points"]

CYLINDER_SIDES = 24


def box_points(sx: float, sy: float, sz: float) -> np.ndarray:
    """Corners (8, 3) of a box with sides (sx, sy, sz) centred on the origin."""
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    return corners * np.array([sx, sy, sz]) / 2.0


def cylinder_points(radius: float, height: float, sides: int = CYLINDER_SIDES) -> np.ndarray:
    """Rings (2 sides, 3) of a z-axis cylinder standing on z = 0."""
    ang = 2 * np.pi * np.arange(sides) / sides
    ring = np.stack([radius * np.cos(ang), radius * np.sin(ang)], axis=1)
    return np.concatenate([np.c_[ring, np.zeros(sides)], np.c_[ring, np.full(sides, height)]])


def sphere_points(radius: float, rings: int = 10, sides: int = 20) -> np.ndarray:
    """Points on ``rings`` latitude circles at polar angles (k + 1/2) pi / rings, centred on 0."""
    polar = (np.arange(rings) + 0.5) * np.pi / rings
    ang = 2 * np.pi * np.arange(sides) / sides
    pol, az = np.meshgrid(polar, ang, indexing="ij")
    pts = np.stack([np.sin(pol) * np.cos(az), np.sin(pol) * np.sin(az), np.cos(pol)], axis=-1)
    return radius * pts.reshape(-1, 3)


def capsule_points(radius: float, length: float, sides: int = 16, rings: int = 4) -> np.ndarray:
    """A capsule of total ``length`` along x, centred on 0, lying on a flat strip at the bottom."""
    half = length / 2 - radius
    ang = -np.pi / 2 + np.pi / sides + 2 * np.pi * np.arange(sides) / sides
    circle = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    pts = [np.c_[np.full(sides, s * half), radius * circle] for s in (-1, 1)]
    for polar in (np.arange(rings) + 0.5) * (np.pi / 2) / rings:
        for s in (-1, 1):
            x = s * (half + radius * np.cos(polar))
            pts.append(np.c_[np.full(sides, x), radius * np.sin(polar) * circle])
    pts.append(np.array([[-half - radius, 0, 0], [half + radius, 0, 0]]))
    return np.concatenate(pts)
