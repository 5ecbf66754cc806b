"""Triangle meshes: volumes, centres of mass, inertia, convex hulls, and OBJ / STL / URDF reading.

A mesh is a pair (vertices (V, 3) float64, faces (F, 3) int64). For a closed mesh whose faces wind
counter-clockwise seen from outside, the signed tetrahedra (0, a, b, c) of its faces give

    vol = (1/6) sum_f a . (b x c),    c_m = sum_f vol_f (a + b + c) / 4 / vol,

and the second moments sum_f vol_f / 20 (a a^T + b b^T + c c^T + s s^T), s = a + b + c, give the
inertia tensor I = tr(C) Id - C about the centre (per unit mass after division by vol).
"""

from __future__ import annotations

import functools
import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
from scipy.spatial import ConvexHull, QhullError
from scipy.spatial.transform import Rotation

from simulators.grasping.world.primitives import box_points, cylinder_points, sphere_points

__all__ = [
    "mesh_volume",
    "mesh_center_of_mass",
    "mesh_inertia",
    "is_closed_mesh",
    "hull_mesh",
    "weld",
    "stable_rotation",
    "read_obj_groups",
    "read_mesh",
    "write_obj",
    "read_urdf",
    "urdf_mesh_files",
    "read_object_file",
    "pybullet_data_path",
]


def mesh_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Signed volume of a closed triangle mesh: vertices (V, 3), faces (F, 3); > 0 if outward."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def mesh_center_of_mass(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Centroid (3,) of the solid bounded by a closed mesh (uniform density)."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    vol = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0
    if abs(vol.sum()) < 1e-15:
        return vertices.mean(axis=0)
    return (vol[:, None] * (a + b + c) / 4.0).sum(axis=0) / vol.sum()


def mesh_inertia(vertices: np.ndarray, faces: np.ndarray, center: np.ndarray) -> np.ndarray:
    """Inertia tensor (3, 3) per unit mass about ``center`` of the solid bounded by the mesh."""
    a, b, c = (vertices[faces[:, k]] - center for k in range(3))
    vol = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0
    # second moments of each tetrahedron (origin, a, b, c): vol/20 (sum_i p_i p_i^T + s s^T)
    s = a + b + c
    cov = (
        np.einsum("n,ni,nj->ij", vol, a, a)
        + np.einsum("n,ni,nj->ij", vol, b, b)
        + np.einsum("n,ni,nj->ij", vol, c, c)
        + np.einsum("n,ni,nj->ij", vol, s, s)
    ) / 20.0
    total = vol.sum()
    if abs(total) < 1e-15:
        return np.eye(3) * 1e-6
    cov /= total
    return np.trace(cov) * np.eye(3) - cov


def is_closed_mesh(faces: np.ndarray) -> bool:
    """True if every directed edge has exactly one opposite twin (closed, consistently wound)."""
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    directed = {tuple(e) for e in edges.tolist()}
    if len(directed) != len(edges):
        return False
    return all((b, a) in directed for a, b in directed)


def hull_mesh(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Convex hull of points (P, 3) as a closed outward-wound mesh (vertices, faces)."""
    hull = ConvexHull(points)
    used = np.unique(hull.simplices)
    remap = -np.ones(len(points), dtype=np.int64)
    remap[used] = np.arange(len(used))
    faces = remap[hull.simplices]
    verts = points[used].astype(np.float64)
    a, b, c = (verts[faces[:, k]] for k in range(3))
    flip = np.einsum("ij,ij->i", np.cross(b - a, c - a), hull.equations[:, :3]) < 0
    faces[flip] = faces[flip][:, [0, 2, 1]]
    return verts, faces.astype(np.int64)


def stable_rotation(vertices: np.ndarray, faces: np.ndarray, tol: float = 2e-3) -> np.ndarray:
    """Rotation (3, 3) that leaves a stably resting mesh alone, or turns it onto a stable facet.

    Stable: the centre of mass c projects inside the support polygon (convex hull of the points
    within 0.1 mm of the lowest height) with ``tol`` metres to spare. Otherwise the convex-hull
    facet with the smallest distance to c is put down; that facet always holds c's projection.
    """
    com = mesh_center_of_mass(vertices, faces)
    low = vertices[vertices[:, 2] < vertices[:, 2].min() + 1e-4, :2]
    if len(low) >= 3 and _inside_polygon(com[:2], low, tol):
        return np.eye(3)
    hull = ConvexHull(vertices)
    dist = -(hull.equations[:, :3] @ com + hull.equations[:, 3])
    normal = hull.equations[int(np.argmin(dist)), :3]
    rot, _ = Rotation.align_vectors([[0.0, 0.0, -1.0]], [normal])
    return rot.as_matrix()


def _inside_polygon(point: np.ndarray, points: np.ndarray, tol: float) -> bool:
    try:
        hull = ConvexHull(points)
    except QhullError:  # collinear support points: a line contact is not stable
        return False
    return bool(np.all(hull.equations[:, :2] @ point + hull.equations[:, 2] <= -tol))


def weld(
    vertices: np.ndarray, faces: np.ndarray, tol: float = 1e-9
) -> tuple[np.ndarray, np.ndarray]:
    """Merge vertices closer than ``tol`` (split by texture seams) and drop degenerate faces."""
    keys = np.round(vertices / tol).astype(np.int64)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    faces = inverse.reshape(-1)[faces]
    a, b, c = faces.T
    keep = (a != b) & (b != c) & (c != a)
    return vertices[first], faces[keep]


def pybullet_data_path() -> Path:
    """The folder of the ``pybullet_data`` package (third-party evaluation objects)."""
    import pybullet_data

    return Path(pybullet_data.getDataPath())


def _check_file(path: str | os.PathLike) -> Path:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"mesh file {path} does not exist")
    return path


def read_obj_groups(path: str | os.PathLike) -> list[tuple[np.ndarray, np.ndarray]]:
    """The objects (``o``) or groups (``g``) of a Wavefront OBJ file, each (vertices, faces).

    Polygons are split into triangle fans; each group's vertices are re-indexed from 0. Results
    are kept for the last files read (treat the arrays as read-only).
    """
    path = _check_file(path)
    return list(_read_obj_groups(str(path.resolve()), path.stat().st_mtime_ns))


@functools.lru_cache(maxsize=32)
def _read_obj_groups(name: str, mtime_ns: int) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    path = Path(name)
    verts: list[list[float]] = []
    groups: dict[str, list[list[int]]] = {}
    current = "default"
    try:
        with open(path, errors="replace") as fh:
            for line in fh:
                tok = line.split()
                if not tok:
                    continue
                if tok[0] == "v":
                    verts.append([float(t) for t in tok[1:4]])
                elif tok[0] in ("o", "g"):
                    current = " ".join(tok[1:]) or f"group{len(groups)}"
                elif tok[0] == "f":
                    idx = [int(t.split("/")[0]) for t in tok[1:]]
                    if 0 in idx:
                        raise ValueError(f"face {line.strip()!r} has vertex index 0 (from 1)")
                    idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
                    tris = groups.setdefault(current, [])
                    tris.extend([idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1))
    except (ValueError, IndexError) as err:
        raise ValueError(f"cannot parse OBJ file {path}: {err}") from err
    vertices = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    if not np.isfinite(vertices).all():
        raise ValueError(f"mesh file {path} has NaN or infinite vertex coordinates")
    out = []
    for name, tris in groups.items():
        faces = np.asarray(tris, dtype=np.int64)
        if faces.size and (faces.max() >= len(vertices) or faces.min() < 0):
            bad = faces[(faces >= len(vertices)) | (faces < 0)][0]
            raise ValueError(
                f"OBJ file {path}: a face of group {name!r} refers to vertex {bad + 1}, but the "
                f"file has {len(vertices)} vertices"
            )
        if faces.size == 0:
            continue
        used, local = np.unique(faces, return_inverse=True)
        group = (vertices[used], local.reshape(-1, 3))
        for array in group:
            array.setflags(write=False)  # shared through the cache
        out.append(group)
    if not out:
        raise ValueError(f"mesh file {path} holds no triangle")
    return tuple(out)


def read_mesh(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """A whole OBJ (own parser) or STL (Open3D) mesh, welded: (vertices (V, 3), faces (F, 3))."""
    path = _check_file(path)
    suffix = path.suffix.lower()
    if suffix == ".obj":
        groups = read_obj_groups(path)
        offsets = np.cumsum([0] + [len(v) for v, _ in groups])
        vertices = np.concatenate([v for v, _ in groups])
        faces = np.concatenate([f + o for (_, f), o in zip(groups, offsets, strict=False)])
    elif suffix in (".stl", ".ply", ".off"):
        import open3d as o3d

        mesh = o3d.io.read_triangle_mesh(str(path))
        vertices = np.asarray(mesh.vertices, dtype=np.float64)
        faces = np.asarray(mesh.triangles, dtype=np.int64)
    else:
        raise ValueError(f"unsupported mesh format {path.suffix!r} ({path}); use OBJ or STL")
    if len(vertices) < 4 or len(faces) < 4:
        raise ValueError(
            f"mesh file {path} has {len(vertices)} vertices and {len(faces)} triangles: it is "
            "empty, unreadable, or too few to bound a solid (at least 4 of each)"
        )
    if not np.isfinite(vertices).all():
        raise ValueError(f"mesh file {path} has NaN or infinite vertex coordinates")
    return weld(vertices, faces)


def write_obj(path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Write a mesh as a Wavefront OBJ file."""
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    Path(path).write_text("\n".join(lines) + "\n")


def _origin(element: ET.Element | None) -> np.ndarray:
    """The 4 x 4 transform of a URDF ``<origin xyz rpy>`` (rpy: R = Rz(y) Ry(p) Rx(r))."""
    mat = np.eye(4)
    node = element.find("origin") if element is not None else None
    if node is not None:
        xyz = [float(t) for t in node.get("xyz", "0 0 0").split()]
        rpy = [float(t) for t in node.get("rpy", "0 0 0").split()]
        mat[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix()
        mat[:3, 3] = xyz
    return mat


def _geometry(element: ET.Element, urdf: Path, scale: float) -> list[np.ndarray] | None:
    """Points of the convex pieces of a URDF geometry (object frame), or None if concave."""
    geo = element.find("geometry")
    if geo is None or len(geo) == 0:
        return []
    shape, mat = geo[0], _origin(element)
    if shape.tag == "mesh":
        sc = np.array([float(t) for t in shape.get("scale", "1 1 1").split()]) * scale
        file = _mesh_file(shape, urdf)
        groups = read_obj_groups(file) if file.suffix.lower() == ".obj" else [read_mesh(file)]
        pieces = [v * sc for v, _ in groups]
        if len(pieces) == 1:
            v, f = groups[0]
            v, f = weld(v * sc, f)
            try:
                hull = ConvexHull(v).volume
            except QhullError:
                return None
            if not (is_closed_mesh(f) and mesh_volume(v, f) > 0.97 * hull):
                return None
    elif shape.tag == "box":
        pieces = [box_points(*[float(t) * scale for t in shape.get("size", "0 0 0").split()])]
    elif shape.tag == "sphere":
        pieces = [sphere_points(float(shape.get("radius", "0")) * scale)]
    elif shape.tag == "cylinder":
        r, h = float(shape.get("radius", "0")) * scale, float(shape.get("length", "0")) * scale
        pieces = [cylinder_points(r, h) - [0.0, 0.0, h / 2]]
    else:
        return None
    return [p @ mat[:3, :3].T + mat[:3, 3] for p in pieces]


def _mesh_path(shape: ET.Element, urdf: Path) -> Path:
    """Where the ``filename`` of a URDF ``<mesh>`` points, relative to the URDF's folder."""
    name = shape.get("filename", "")
    if name.startswith("package://"):
        name = name.split("/", 3)[-1]
    if not name:
        raise ValueError(f"URDF file {urdf} has a <mesh> without a filename")
    return urdf.parent / name


def _mesh_file(shape: ET.Element, urdf: Path) -> Path:
    path = _mesh_path(shape, urdf)
    if not path.is_file():
        raise FileNotFoundError(f"URDF file {urdf} references mesh {path}, which does not exist")
    return path


def _parse_urdf(path: Path) -> ET.ElementTree:
    try:
        return ET.parse(path)
    except ET.ParseError as err:
        raise ValueError(f"cannot parse URDF file {path}: {err}") from err


def urdf_mesh_files(path: str | os.PathLike) -> list[Path]:
    """The mesh files (visual and collision) a URDF references, resolved; missing ones too."""
    path = _check_file(path)
    root = _parse_urdf(path).getroot()
    return [_mesh_path(m, path).resolve() for m in root.iter("mesh")]


def read_urdf(path: str | os.PathLike, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray, list]:
    """The first link of a URDF with a visual geometry: (vertices, faces, collision pieces).

    The visual mesh gives the shape (for rendering and volume); the collision geometries give the
    convex pieces (an empty list means: decompose the visual mesh). ``scale`` multiplies both.
    """
    path = _check_file(path)
    for link in _parse_urdf(path).getroot().iter("link"):
        visual = link.find("visual")
        if visual is None or visual.find("geometry") is None:
            continue
        shape, mat = visual.find("geometry")[0], _origin(visual)
        if shape.tag == "mesh":
            sc = np.array([float(t) for t in shape.get("scale", "1 1 1").split()]) * scale
            vertices, faces = read_mesh(_mesh_file(shape, path))
            vertices = vertices * sc
        else:
            points = _geometry(visual, path, scale)
            if not points:
                continue
            vertices, faces = hull_mesh(points[0])
            mat = np.eye(4)
        vertices = vertices @ mat[:3, :3].T + mat[:3, 3]
        pieces: list[np.ndarray] = []
        for col in link.findall("collision"):
            got = _geometry(col, path, scale)
            if got is None:
                pieces = []
                break
            pieces.extend(got)
        return vertices, faces, pieces
    raise ValueError(f"URDF file {path} has no link with a visual geometry")


def read_object_file(
    path: str | os.PathLike, scale: float = 1.0
) -> tuple[np.ndarray, np.ndarray, list]:
    """An OBJ / STL / URDF file as (vertices, faces, convex pieces), lengths times ``scale``.

    An OBJ file with several objects or groups gives one convex piece per group (the format of
    VHACD's output); a single mesh gives none (it is decomposed when loaded if it is concave).
    """
    path = _check_file(path)
    if path.suffix.lower() == ".urdf":
        return read_urdf(path, scale)
    vertices, faces = read_mesh(path)
    pieces: list[np.ndarray] = []
    if path.suffix.lower() == ".obj":
        groups = read_obj_groups(path)
        if len(groups) > 1:
            pieces = [v * scale for v, _ in groups if len(v) >= 4]
    return vertices * scale, faces, pieces
