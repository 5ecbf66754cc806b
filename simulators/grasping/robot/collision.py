r"""Collision checking of arm configurations against what the robot knows: the table and V.

The robot never sees the true object mesh. It knows

* the **table**: the plane z = 0 of S (the table top; the robot's pedestal stands beside the
  table and below nothing the arm reaches), which no link but the base and the shoulder may
  come within ``table_margin`` of;
* **V**, the fused TSDF (the 120^3 grid ``Scene.tsdf_fine``), read as an occupancy grid: a
  voxel is occupied when its value is negative (observed behind a surface) and it lies at
  least ``min_height`` above the table (the depth noise lifts the fused table top by up to
  about 12 mm, see ``perception.tsdf``), and every voxel under an occupied one in its column
  is occupied too (an object rests on the table, so what hides below its top is solid or
  unseen: the conservative reading).

**Arm geometry as spheres.** Every collision shape of the arm body (cylinders and boxes, see
``ur5.link_shapes`` and the hand's boxes) is covered by spheres: a cylinder of radius r and
length L by n = ceil(L / r) spheres on its axis with radius sqrt(r^2 + (L / 2n)^2); a box by
a grid of cells no longer than ``max_cell`` per side, one sphere per cell of radius half
the cell's diagonal. The spheres contain the shapes, so the checks are conservative.

**Distance to V.** The Euclidean distance transform D of the free voxels (scipy's
``distance_transform_edt``; D = 0 on occupied voxels) gives, for a sphere centre p in voxel
c, the lower bound d(p, O) >= D(c) - sqrt(3) s (s = voxel size: p lies within half a voxel
diagonal of c, and an occupied voxel reaches half a diagonal beyond its centre). Outside the
grid, with p' the projection of p on the cube, d(p, O)^2 >= |p - p'|^2 + d(p', O)^2 (the
projection onto a convex set makes an obtuse angle with every point of it), and
d(p, O) >= d(p, B) for the bounding box B of the occupied voxels. A sphere of
radius r collides when that bound is below r + ``margin``.

**Self-collision**: the spheres of the wrist, the tool and the hand against those of the base,
the shoulder and the upper arm (the pairs a folded UR5 can bring together).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as pb
from scipy.ndimage import distance_transform_edt

from simulators.grasping.robot.kinematics import UR5Arm
from simulators.grasping.robot.ur5 import link_frames

__all__ = ["CollisionConfig", "VoxelObstacles", "SphereModel", "ArmCollisionChecker"]


@dataclass(frozen=True)
class CollisionConfig:
    """Margins of the collision checks (m).

    Args:
        margin: clearance kept from V's occupied voxels.
        table_margin: clearance kept from the table plane.
        self_margin: clearance between the self-collision groups.
        min_height: voxels lower than this above the table are not obstacles (the table's own
            noise); the table plane covers them.
        max_cell: longest side of a box's covering cell.
    """

    margin: float = 0.01
    table_margin: float = 0.005
    self_margin: float = 0.0
    min_height: float = 0.015
    max_cell: float = 0.04


class VoxelObstacles:
    """The occupied voxels of a TSDF and their distance transform (module docstring).

    Args:
        grid: (N, N, N) TSDF, [x, y, z], negative behind surfaces.
        size: side of the cube (m).
        origin: (3,) lower corner of the cube in S.
        min_height: lowest obstacle height above z = 0 (m).
    """

    def __init__(self, grid: np.ndarray, size: float, origin, min_height: float = 0.015) -> None:
        grid = np.asarray(grid)
        if grid.ndim != 3 or len(set(grid.shape)) != 1:
            raise ValueError(f"grid must have shape (N, N, N), got {grid.shape}")
        if not np.all(np.isfinite(grid)):  # a NaN voxel would silently read as free space
            raise ValueError("grid has NaN or infinite values")
        if not (np.isfinite(size) and size > 0) or not np.isfinite(min_height):
            raise ValueError(
                f"size must be finite and > 0, min_height finite: {size}, {min_height}"
            )
        if np.shape(origin) != (3,) or not np.all(np.isfinite(origin)):
            raise ValueError(f"origin must be 3 finite numbers, got {origin}")
        n = grid.shape[0]
        self.size = float(size)
        self.voxel = self.size / n
        self.origin = np.asarray(origin, dtype=float)
        z = self.origin[2] + (np.arange(n) + 0.5) * self.voxel
        occupied = (grid < 0) & (z >= min_height)[None, None, :]
        # Fill every column from the table up to its highest occupied voxel.
        occupied = np.flip(np.maximum.accumulate(np.flip(occupied, axis=2), axis=2), axis=2)
        occupied &= (z >= 0)[None, None, :]
        self.occupied = occupied
        if occupied.any():
            self.distance = distance_transform_edt(~occupied) * self.voxel
            cells = np.argwhere(occupied)
            self.box = (
                self.origin + cells.min(axis=0) * self.voxel,
                self.origin + (cells.max(axis=0) + 1) * self.voxel,
            )
        else:
            self.distance = np.full(grid.shape, np.inf)
            self.box = (np.full(3, np.inf), np.full(3, -np.inf))

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """Lower bounds (P,) of the distances from ``points`` (P, 3) to the occupied voxels."""
        n = self.occupied.shape[0]
        rel = (points - self.origin) / self.voxel
        idx = np.clip(np.floor(rel).astype(int), 0, n - 1)
        inside = np.clip(rel, 0.0, n) * self.voxel + self.origin
        outside = _norm3(points - inside)
        d = self.distance[idx[:, 0], idx[:, 1], idx[:, 2]] - np.sqrt(3.0) * self.voxel
        d = np.maximum(d, 0.0)
        lo, hi = self.box
        to_box = _norm3(np.maximum(0.0, np.maximum(lo - points, points - hi)))
        return np.maximum(np.sqrt(outside**2 + d**2), to_box)


def _norm3(v: np.ndarray) -> np.ndarray:
    """|v| over the last axis of v (..., 3), summed as ``np.linalg.norm`` sums (x^2 + y^2) +
    z^2, without its reduction's cost on short rows."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    return np.sqrt(x * x + y * y + z * z)


def _cover_cylinder(radius: float, length: float) -> tuple[np.ndarray, np.ndarray]:
    n = max(1, int(np.ceil(length / radius)))
    z = (np.arange(n) + 0.5) / n * length - length / 2
    r = np.hypot(radius, length / (2 * n))
    return np.stack([np.zeros(n), np.zeros(n), z], axis=1), np.full(n, r)


def _cover_box(size, max_cell: float) -> tuple[np.ndarray, np.ndarray]:
    size = np.asarray(size, dtype=float)
    counts = np.maximum(1, np.ceil(size / max_cell).astype(int))
    cell = size / counts
    axes = [(np.arange(k) + 0.5) * c - s / 2 for k, c, s in zip(counts, cell, size, strict=True)]
    centres = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    return centres, np.full(len(centres), 0.5 * float(np.linalg.norm(cell)))


class SphereModel:
    """Spheres covering the collision shapes of every link of an arm body (module docstring).

    Each sphere is attached to one frame of ``ur5.link_frames``: the base (0), a UR5 link
    (1..6) or the flange (7; the coupling, the camera and the open hand are rigid there), so
    that its centres follow from the joint angles by numpy forward kinematics, batched.

    Attributes:
        links: (K,) pybullet link index of each sphere (-1 = base).
        frames: (K,) index of the chain frame each sphere rides on.
        local: (K, 3) sphere centres in that frame.
        radii: (K,) radii (m).
    """

    def __init__(self, arm: UR5Arm, max_cell: float = 0.04) -> None:
        c = arm.client
        arm.set_joints(arm.home)
        names = arm.link_index
        chain = [names[f"ur5_link_{i}"] for i in range(1, 7)]
        home_frames = link_frames(arm.home, arm.config)
        links, frames, local, radii = [], [], [], []
        for link in range(-1, pb.getNumJoints(arm.body, physicsClientId=c)):
            if link == -1:
                pos, orn = pb.getBasePositionAndOrientation(arm.body, physicsClientId=c)
            else:
                pos, orn = pb.getLinkState(
                    arm.body, link, computeForwardKinematics=True, physicsClientId=c
                )[:2]
            R_link = np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
            frame = 0 if link == -1 else chain.index(link) + 1 if link in chain else 7
            F = home_frames[frame]
            for shape in pb.getCollisionShapeData(arm.body, link, physicsClientId=c):
                kind, dims, spos, sorn = shape[2], shape[3], shape[5], shape[6]
                if kind == pb.GEOM_CYLINDER:
                    centres, r = _cover_cylinder(dims[1], dims[0])
                elif kind == pb.GEOM_BOX:
                    centres, r = _cover_box(dims, max_cell)
                else:
                    continue
                R = np.array(pb.getMatrixFromQuaternion(sorn)).reshape(3, 3)
                world = (centres @ R.T + np.asarray(spos)) @ R_link.T + np.asarray(pos)
                local.append((world - F[:3, 3]) @ F[:3, :3])
                radii.append(r)
                links.append(np.full(len(r), link))
                frames.append(np.full(len(r), frame))
        self.links = np.concatenate(links)
        self.frames = np.concatenate(frames)
        self.local = np.concatenate(local)
        self.radii = np.concatenate(radii)
        self.config = arm.config

    def centres(self, q) -> np.ndarray:
        """World sphere centres (..., K, 3) at the joint angles q (..., 6): R_k c_k + t_k, with
        (R_k, t_k) the frame of sphere k and c_k its centre in that frame."""
        F = link_frames(q, self.config)[..., self.frames, :, :]
        R, c = F[..., :3, :3], self.local
        turned = R[..., 0] * c[:, 0, None] + R[..., 1] * c[:, 1, None] + R[..., 2] * c[:, 2, None]
        return turned + F[..., :3, 3]


class ArmCollisionChecker:
    """Is an arm configuration free of the table, of V and of itself? (Module docstring.)

    Args:
        arm: the arm body (with the hand) whose spheres are checked.
        config: margins.
    """

    def __init__(self, arm: UR5Arm, config: CollisionConfig | None = None) -> None:
        self.arm = arm
        self.config = config or CollisionConfig()
        self.spheres = SphereModel(arm, self.config.max_cell)
        names = arm.link_index
        on_pedestal = {-1, names["ur5_link_1"]}
        self._table = np.flatnonzero(~np.isin(self.spheres.links, list(on_pedestal)))
        near_base = [-1, names["ur5_link_1"], names["ur5_link_2"]]
        links = self.spheres.links
        self._self_a = np.flatnonzero(np.isin(links, near_base))
        self._self_b = np.flatnonzero(
            np.isin(links, [names["ur5_link_5"], names["ur5_link_6"]]) | (self.spheres.frames == 7)
        )
        hand = np.isin(links, list(arm.hand_links))
        self._arm_table = np.setdiff1d(self._table, np.flatnonzero(hand))
        self.obstacles: VoxelObstacles | None = None
        self.checks = 0

    def set_obstacles(self, obstacles: VoxelObstacles | None) -> None:
        """The V the robot knows (None: the table alone)."""
        self.obstacles = obstacles

    def clearances(self, q, margins: bool = True) -> np.ndarray:
        """Smallest clearances (m) at the configurations q (..., 6): (..., 3) for (table, V,
        self); negative means a collision (margins subtracted when ``margins``)."""
        cfg = self.config
        q = np.asarray(q, dtype=float)
        p = self.spheres.centres(q)
        r = self.spheres.radii
        m = (cfg.table_margin, cfg.margin, cfg.self_margin) if margins else (0.0, 0.0, 0.0)
        t = self._table
        table = np.min(p[..., t, 2] - r[t], axis=-1) - m[0]
        if self.obstacles is not None:
            d = self.obstacles.clearance(p.reshape(-1, 3)).reshape(p.shape[:-1])
            v = np.min(d - r, axis=-1) - m[1]
        else:
            v = np.full(q.shape[:-1], np.inf)
        a, b = self._self_a, self._self_b
        gaps = _norm3(p[..., a, None, :] - p[..., None, b, :]) - r[a, None] - r[None, b]
        return np.stack([table, v, gaps.min(axis=(-2, -1)) - m[2]], axis=-1)

    def arm_table_clearance(self, q) -> np.ndarray:
        """(...,) clearance (m, margin subtracted) of the arm's links, the coupling and the
        camera, not the hand, from the table plane at q (..., 6): the hand meets the table
        and the object by design near h, the arm must not."""
        p = self.spheres.centres(np.asarray(q, dtype=float))
        t = self._arm_table
        return np.min(p[..., t, 2] - self.spheres.radii[t], axis=-1) - self.config.table_margin

    def valid_many(self, q) -> np.ndarray:
        """(...,) bool: inside the joint limits and clear of the table, V and itself."""
        q = np.asarray(q, dtype=float)
        self.checks += int(np.prod(q.shape[:-1]))
        inside = np.all((q >= self.arm.lower - 1e-9) & (q <= self.arm.upper + 1e-9), axis=-1)
        return inside & np.all(self.clearances(q) >= 0.0, axis=-1)

    def valid(self, q) -> bool:
        """True when q (6,) is inside the joint limits and clear of the table, V and itself."""
        return bool(self.valid_many(np.asarray(q, dtype=float)))

    def segment_valid(self, q0, q1, resolution: float) -> bool:
        """Every configuration on the straight joint-space segment q0 -> q1, at most
        ``resolution`` (rad, Euclidean) apart, is valid (the ends included)."""
        q0, q1 = np.asarray(q0, dtype=float), np.asarray(q1, dtype=float)
        if not (np.isfinite(resolution) and resolution > 0):
            raise ValueError(f"segment_valid: resolution must be finite and > 0, got {resolution}")
        n = max(1, int(np.ceil(np.linalg.norm(q1 - q0) / resolution)))
        s = np.linspace(0.0, 1.0, n + 1)[:, None]
        return bool(np.all(self.valid_many(q0 + s * (q1 - q0))))
