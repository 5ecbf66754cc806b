"""One rigid object: its mesh in the object frame, its convex collision pieces, its PyBullet body.

An object is an :class:`ObjectSpec`: a closed triangle mesh in the *object frame* (metres, the
object's lowest point at z = 0, its xy bounding box centred on the origin) plus the convex pieces
that make up its collision shape in PyBullet. Masses follow from a density rho and the mesh volume,
computed with signed tetrahedra,

    vol = (1/6) sum_f  v_a(f) . (v_b(f) x v_c(f)),

which is positive for a closed mesh whose faces wind counter-clockwise seen from outside.

Every object is put on a statically stable face by :func:`make_spec` (the object's centre of mass
projects inside the support polygon of its lowest points; otherwise it is turned onto the
convex-hull facet nearest to the centre of mass, which is always stable), so that it rests where
it is placed. Concave meshes without a convex decomposition are decomposed by ``pybullet.vhacd``
and the result is cached on disk under the system's temporary directory (:func:`cache_dir`).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as pb
from scipy.spatial import ConvexHull, QhullError

from simulators.grasping.hand.sizes import TRAINED_OBJECT_SIZES, ObjectSizes
from simulators.grasping.world import meshes
from simulators.grasping.world.meshes import (
    hull_mesh,
    is_closed_mesh,
    mesh_center_of_mass,
    mesh_inertia,
    mesh_volume,
)

__all__ = [
    "ObjectSpec",
    "make_spec",
    "fit_to_hand",
    "collision_parts",
    "load_object",
    "world_mesh",
    "object_pose_in_world",
    "cache_dir",
]


def cache_dir() -> Path:
    """Folder for generated files (collision pieces, VHACD output): ``<tmp>/sbi_manifold_grasping``.

    The environment variable ``SBI_GRASP_CACHE`` replaces the temporary directory.
    """
    path = Path(os.environ.get("SBI_GRASP_CACHE", tempfile.gettempdir())) / "sbi_manifold_grasping"
    path.mkdir(parents=True, exist_ok=True)
    return path


# ----------------------------------------------------------------------------------------------
# The object


@dataclass(frozen=True, eq=False)
class ObjectSpec:
    """A rigid object: a triangle mesh in the object frame and its convex collision pieces.

    Args:
        name: a name unique within its set, e.g. ``"train/0007-box"``.
        vertices: (V, 3) float64, metres, lowest point at z = 0, xy bounding box centred.
        faces: (F, 3) int64 indices into ``vertices``, counter-clockwise seen from outside.
        is_convex: whether the mesh is convex (one collision hull).
        source: where it came from (``"procedural:box"``, a file path, ...).
        parts: convex pieces of the collision shape, each a (P_i, 3) vertex array in the object
            frame. Empty: the hull of ``vertices`` if convex, else a VHACD decomposition.
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    is_convex: bool
    source: str
    parts: tuple[np.ndarray, ...] = ()

    @functools.cached_property
    def volume(self) -> float:
        """Volume in m^3 (signed-tetrahedron volume; the parts' hull volumes if not closed)."""
        vol = mesh_volume(self.vertices, self.faces)
        if vol <= 0.0 or not is_closed_mesh(self.faces):
            vol = sum(ConvexHull(p).volume for p in collision_parts(self))
        return vol

    @functools.cached_property
    def center_of_mass(self) -> np.ndarray:
        """Centre of mass (3,) in the object frame, for a uniform density."""
        return mesh_center_of_mass(self.vertices, self.faces)

    @functools.cached_property
    def inertia_per_mass(self) -> np.ndarray:
        """Inertia tensor (3, 3) per kg about the centre of mass, object axes."""
        return mesh_inertia(self.vertices, self.faces, self.center_of_mass)

    @property
    def extents(self) -> np.ndarray:
        """Side lengths (3,) of the axis-aligned bounding box in the object frame."""
        return self.vertices.max(axis=0) - self.vertices.min(axis=0)

    @property
    def xy_radius(self) -> float:
        """Largest horizontal distance of a vertex from the object frame's z axis (metres)."""
        return float(np.linalg.norm(self.vertices[:, :2], axis=1).max())

    def mass(self, density: float) -> float:
        """Mass in kg for a density in kg/m^3."""
        return float(density * self.volume)


def make_spec(
    name: str,
    vertices: np.ndarray,
    faces: np.ndarray,
    source: str,
    parts: Sequence[np.ndarray] = (),
    is_convex: bool | None = None,
    fit: bool = False,
    sizes: ObjectSizes = TRAINED_OBJECT_SIZES,
) -> ObjectSpec:
    """Build an :class:`ObjectSpec`: put the mesh on a stable face and into the object frame.

    With ``fit``, the result is then scaled uniformly into ``sizes`` (:func:`fit_to_hand`; a
    hand's ``Hand.object_sizes``, by default the range of the procedural sets).
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) < 4 or len(faces) < 4:
        raise ValueError(f"mesh of {name!r} ({source}) is empty or not (V, 3) / (F, 3)")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise ValueError(f"mesh of {name!r} ({source}) has face indices out of range")
    parts = [np.asarray(p, dtype=np.float64) for p in parts]
    try:
        hull_vol = ConvexHull(vertices).volume
        rot = meshes.stable_rotation(vertices, faces)
    except QhullError as err:
        raise ValueError(f"mesh of {name!r} ({source}) is flat or degenerate") from err
    if is_convex is None:
        is_convex = is_closed_mesh(faces) and mesh_volume(vertices, faces) > 0.97 * hull_vol
    vertices = vertices @ rot.T
    parts = [p @ rot.T for p in parts]
    low, high = vertices.min(axis=0), vertices.max(axis=0)
    shift = np.array([-(low[0] + high[0]) / 2, -(low[1] + high[1]) / 2, -low[2]])
    factor = fit_to_hand(vertices, sizes) if fit else 1.0
    return ObjectSpec(
        name=name,
        vertices=(vertices + shift) * factor,
        faces=faces,
        is_convex=bool(is_convex),
        source=source,
        parts=tuple((p + shift) * factor for p in parts),
    )


def fit_to_hand(vertices: np.ndarray, sizes: ObjectSizes = TRAINED_OBJECT_SIZES) -> float:
    """Uniform scale factor that brings a mesh to the hand's range of sizes.

    The factor is 1 when the longest side of the bounding box lies in ``sizes.longest`` and the
    shortest side is at most ``sizes.shortest_max`` (metres); otherwise it is the smallest
    change that does.
    """
    longest, shortest_max = sizes.longest, sizes.shortest_max
    ext = vertices.max(axis=0) - vertices.min(axis=0)
    scale = 1.0
    if ext.max() > longest[1]:
        scale = longest[1] / ext.max()
    elif ext.max() < longest[0]:
        scale = longest[0] / ext.max()
    if ext.min() * scale > shortest_max:
        scale = shortest_max / ext.min()
    return float(scale)


# ----------------------------------------------------------------------------------------------
# Collision pieces, PyBullet bodies and world-frame meshes


_PARTS_MEMO: dict[str, tuple[np.ndarray, ...]] = {}


def _mesh_key(vertices: np.ndarray, faces: np.ndarray) -> str:
    digest = hashlib.sha1(np.ascontiguousarray(vertices, dtype=np.float64).tobytes())
    digest.update(np.ascontiguousarray(faces, dtype=np.int64).tobytes())
    return digest.hexdigest()[:20]


def collision_parts(spec: ObjectSpec) -> tuple[np.ndarray, ...]:
    """Convex pieces (each (P_i, 3)) of the object's collision shape, object frame."""
    if spec.parts:
        return spec.parts
    if spec.is_convex:
        return (spec.vertices,)
    key = _mesh_key(spec.vertices, spec.faces)
    if key not in _PARTS_MEMO:
        _PARTS_MEMO[key] = _vhacd_parts(spec.vertices, spec.faces, key)
    return _PARTS_MEMO[key]


def _vhacd_parts(vertices: np.ndarray, faces: np.ndarray, key: str) -> tuple[np.ndarray, ...]:
    """Approximate convex decomposition by ``pybullet.vhacd``, cached as ``<key>_vhacd.obj``."""
    out = cache_dir() / f"{key}_vhacd.obj"
    if not out.exists():
        src = cache_dir() / f"{key}_in.obj"
        meshes.write_obj(src, vertices, faces)
        tmp = out.with_suffix(f".{os.getpid()}.tmp.obj")
        client = pb.connect(pb.DIRECT)
        try:
            with _silenced_stdout():
                pb.vhacd(
                    str(src),
                    str(tmp),
                    str(cache_dir() / "vhacd.log"),
                    resolution=100000,
                    physicsClientId=client,
                )
        finally:
            pb.disconnect(client)
        os.replace(tmp, out)
    groups = meshes.read_obj_groups(out)
    parts = tuple(v for v, _ in groups if len(v) >= 4)
    if not parts:
        raise ValueError(f"convex decomposition of the mesh produced nothing ({out})")
    return parts


@contextlib.contextmanager
def _silenced_stdout() -> Iterator[None]:
    """Silence C-level stdout (VHACD prints its progress)."""
    fd = os.dup(1)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 1)
            yield
    finally:
        os.dup2(fd, 1)
        os.close(fd)


def _part_file(part: np.ndarray) -> str:
    verts, faces = hull_mesh(part)
    path = cache_dir() / f"{_mesh_key(verts, faces)}_part.obj"
    if not path.exists():
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        meshes.write_obj(tmp, verts, faces)
        os.replace(tmp, path)
    return str(path)


def object_pose_in_world(position: Sequence[float], yaw: float) -> tuple[np.ndarray, np.ndarray]:
    """Rotation (3, 3) and translation (3,) of the object frame for a position and a yaw (rad)."""
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return rot, np.asarray(position, dtype=np.float64)


def world_mesh(
    spec: ObjectSpec, position: Sequence[float], yaw: float
) -> tuple[np.ndarray, np.ndarray]:
    """The object's mesh in the world: vertices (V, 3) float64 and faces (F, 3) int64.

    ``position`` is where the object frame's origin (bottom centre) goes, ``yaw`` (rad) about z.
    """
    rot, trans = object_pose_in_world(position, yaw)
    return spec.vertices @ rot.T + trans, spec.faces


def load_object(
    client_id: int,
    spec: ObjectSpec,
    position: Sequence[float],
    yaw: float,
    mass: float,
    lateral_friction: float,
    spinning_friction: float,
    rgba: Sequence[float] = (0.85, 0.45, 0.2, 1.0),
) -> int:
    """Create the object as a PyBullet body and return its unique id.

    The body's link frame is the object frame, placed at ``position`` (bottom centre, metres) with
    ``yaw`` (rad) about z; its inertial frame sits at the mesh's centre of mass, so PyBullet's
    ``getBasePositionAndOrientation`` (and ``resetBasePositionAndOrientation``) use the centre of
    mass, not the object frame (see
    ``simulators.grasping.world.scene.World.object_pose`` for the object frame). The inertia is the
    mesh's (diagonal in object axes) times ``mass``; rolling friction is 0.
    """
    if mass <= 0 or not np.isfinite(mass):
        raise ValueError(f"mass must be positive and finite, got {mass}")
    parts = collision_parts(spec)
    if len(parts) == 1:
        col = pb.createCollisionShape(
            pb.GEOM_MESH, vertices=parts[0].tolist(), physicsClientId=client_id
        )
    else:
        files = [_part_file(p) for p in parts]
        col = pb.createCollisionShapeArray(
            [pb.GEOM_MESH] * len(files),
            fileNames=files,
            meshScales=[[1.0, 1.0, 1.0]] * len(files),
            physicsClientId=client_id,
        )
    vis = pb.createVisualShape(
        pb.GEOM_MESH,
        vertices=spec.vertices.tolist(),
        indices=spec.faces.reshape(-1).tolist(),
        rgbaColor=list(rgba),
        physicsClientId=client_id,
    )
    if col < 0 or vis < 0:
        raise ValueError(f"PyBullet could not create the shapes of {spec.name!r} ({spec.source})")
    _, trans = object_pose_in_world(position, yaw)
    com = spec.center_of_mass
    body = pb.createMultiBody(
        baseMass=float(mass),
        baseCollisionShapeIndex=col,
        baseVisualShapeIndex=vis,
        basePosition=trans.tolist(),  # the link frame here; PyBullet reports the COM afterwards
        baseOrientation=[0.0, 0.0, float(np.sin(yaw / 2)), float(np.cos(yaw / 2))],
        baseInertialFramePosition=com.tolist(),
        physicsClientId=client_id,
    )
    pb.changeDynamics(
        body,
        -1,
        lateralFriction=float(lateral_friction),
        spinningFriction=float(spinning_friction),
        rollingFriction=0.0,
        localInertiaDiagonal=(float(mass) * np.diag(spec.inertia_per_mass)).tolist(),
        physicsClientId=client_id,
    )
    return body
