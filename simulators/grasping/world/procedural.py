"""Procedural objects for training: primitives, random convex hulls and concave composites.

Every generator takes a ``numpy.random.Generator`` and returns ``(vertices, faces, parts,
is_convex)``: a closed outward-wound mesh and, for composites, its convex pieces (each a point
array whose convex hull is one collision piece; the mesh is the union of the pieces' hull
meshes). Sizes suit the Robotiq 3F hand: the longest side lies in [3, 12] cm and the shortest
side is at most 9 cm.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from simulators.grasping.world.meshes import hull_mesh, stable_rotation
from simulators.grasping.world.primitives import (
    CYLINDER_SIDES,
    box_points,
    capsule_points,
    cylinder_points,
    sphere_points,
)

__all__ = ["FAMILIES", "make_procedural"]

MIN_SIZE, MAX_SIZE, MAX_GRASP = 0.03, 0.12, 0.09  # metres

Generated = tuple[np.ndarray, np.ndarray, list[np.ndarray], bool]


def _sides(rng: np.random.Generator) -> np.ndarray:
    """Three side lengths in [3, 12] cm with the shortest at most 9 cm."""
    dims = rng.uniform(MIN_SIZE, MAX_SIZE, size=3)
    if dims.min() > MAX_GRASP:
        dims[np.argmin(dims)] = rng.uniform(MIN_SIZE, MAX_GRASP)
    return dims


def _convex(points: np.ndarray) -> Generated:
    vertices, faces = hull_mesh(points)
    return vertices, faces, [], True


def _composite(parts: list[np.ndarray]) -> Generated:
    meshes = [hull_mesh(p) for p in parts]
    offsets = np.cumsum([0] + [len(v) for v, _ in meshes])
    vertices = np.concatenate([v for v, _ in meshes])
    faces = np.concatenate([f + o for (_, f), o in zip(meshes, offsets, strict=False)])
    return vertices, faces, [v for v, _ in meshes], False


def _box(rng: np.random.Generator) -> Generated:
    return _convex(box_points(*_sides(rng)))


def _cylinder(rng: np.random.Generator) -> Generated:
    radius, height = rng.uniform(0.015, MAX_GRASP / 2), rng.uniform(MIN_SIZE, MAX_SIZE)
    pts = cylinder_points(radius, height)
    if rng.random() < 0.3:  # lying on its side, on a flat face of the polygon
        turn = np.pi / CYLINDER_SIDES
        c, s = np.cos(turn), np.sin(turn)
        pts = pts @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T
        pts = pts[:, [2, 0, 1]]
    return _convex(pts)


def _sphere(rng: np.random.Generator) -> Generated:
    return _convex(sphere_points(rng.uniform(MIN_SIZE, MAX_GRASP) / 2))


def _capsule(rng: np.random.Generator) -> Generated:
    radius = rng.uniform(0.015, 0.035)
    length = rng.uniform(max(MIN_SIZE, 2 * radius + 0.01), MAX_SIZE)
    return _convex(capsule_points(radius, length))


def _random_convex(rng: np.random.Generator) -> Generated:
    pts = rng.normal(size=(int(rng.integers(8, 31)), 3))
    vertices, faces = hull_mesh(pts)
    vertices = vertices @ stable_rotation(vertices, faces).T  # an affine rescale keeps it stable
    vertices = (vertices - vertices.min(axis=0)) / np.ptp(vertices, axis=0) * _sides(rng)
    return vertices, faces, [], True


def _l_shape(rng: np.random.Generator) -> Generated:
    t, h = rng.uniform(0.02, 0.04), rng.uniform(0.02, 0.05)
    a, b = rng.uniform(0.06, MAX_SIZE, size=2)
    arm = box_points(a, t, h) + [a / 2, t / 2, h / 2]
    leg = box_points(t, b - t, h) + [t / 2, t + (b - t) / 2, h / 2]
    return _composite([arm, leg])


def _t_shape(rng: np.random.Generator) -> Generated:
    t, h = rng.uniform(0.02, 0.04), rng.uniform(0.02, 0.05)
    a, b = rng.uniform(0.06, MAX_SIZE, size=2)
    bar = box_points(a, t, h) + [0.0, t / 2, h / 2]
    stem = box_points(t, b - t, h) + [0.0, t + (b - t) / 2, h / 2]
    return _composite([bar, stem])


def _mug(rng: np.random.Generator, sides: int = 12, segments: int = 6) -> Generated:
    """A hollow cylinder (wall 6 mm, bottom 8 mm) with a half-ring handle on its +x side."""
    radius, height = rng.uniform(0.03, 0.042), rng.uniform(0.065, 0.11)
    wall, bottom = 0.006, 0.008
    ang = 2 * np.pi * np.arange(sides + 1) / sides
    parts = [cylinder_points(radius, bottom, sides)]
    for a0, a1 in zip(ang[:-1], ang[1:], strict=False):
        dirs = np.array([[np.cos(a0), np.sin(a0)], [np.cos(a1), np.sin(a1)]])
        ring = np.concatenate([dirs * (radius - wall), dirs * radius])
        levels = [np.c_[ring, np.full(4, z)] for z in (bottom, height)]
        parts.append(np.concatenate(levels))
    arc = rng.uniform(0.018, min(0.025, height / 2 - 0.006))
    tube, width = 0.008, 0.012
    centre = np.array([radius - 0.002, 0.0, height / 2])
    alpha = np.linspace(-np.pi / 2, np.pi / 2, segments + 1)
    for a0, a1 in zip(alpha[:-1], alpha[1:], strict=False):
        pts = [
            centre + [rho * np.cos(a), y, rho * np.sin(a)]
            for a in (a0, a1)
            for rho in (arc - tube / 2, arc + tube / 2)
            for y in (-width / 2, width / 2)
        ]
        parts.append(np.array(pts))
    return _composite(parts)


GENERATORS: dict[str, Callable[[np.random.Generator], Generated]] = {
    "box": _box,
    "cylinder": _cylinder,
    "sphere": _sphere,
    "capsule": _capsule,
    "convex": _random_convex,
    "l_shape": _l_shape,
    "t_shape": _t_shape,
    "mug": _mug,
}
# probability of each family in the procedural sets
FAMILIES: dict[str, float] = {
    "box": 0.2,
    "cylinder": 0.2,
    "sphere": 0.1,
    "capsule": 0.1,
    "convex": 0.25,
    "l_shape": 0.05,
    "t_shape": 0.05,
    "mug": 0.05,
}


def make_procedural(family: str, rng: np.random.Generator) -> Generated:
    """Generate one object of ``family`` (a key of :data:`FAMILIES`)."""
    if family not in GENERATORS:
        raise ValueError(f"unknown object family {family!r}; valid: {list(GENERATORS)}")
    return GENERATORS[family](rng)
