"""TSDF fusion of depth images over the workspace, and what the grasp model reads from it.

**Fusion** (Curless & Levoy 1996, as in VGN). For a voxel centre x and a view with depth image
D, camera T_cw and intrinsics K, let (u, v, z) be the pixel and depth of T_cw x and
s = D(u, v) - z the signed distance along the ray. Each view with s > -t (t = truncation
distance) updates the voxel's running weighted mean of min(1, s / t) with weight 1. Open3D's
``UniformTSDFVolume`` (legacy pipeline, open3d 0.19) does exactly this.

**Grid convention** (shared by the whole package). ``grid`` has shape (N, N, N), float32, indexed
[i, j, k] = [x, y, z]; voxel (i, j, k) has centre origin + (i + 1/2, j + 1/2, k + 1/2) l / N;
values lie in [-1, 1] (truncated SDF over t), positive in free space, negative behind
surfaces. Open3D returns (tsdf, weight) per voxel with tsdf = 0 and weight = 0 for every voxel
no view updated: voxels outside all camera frusta, or more than t behind every observed
surface (e.g. the core of a large object). Those *unobserved* voxels are set to 1.0 here.

**Surface points.** Along each grid axis, between neighbouring voxel centres with values a and b
of opposite sign, the zero crossing is at the fraction a / (a - b) of the way. A jump
|a - b| >= 1 is not a surface but the border between the truncated band behind a surface
(values near -1) and unobserved voxels (1.0), and is skipped. The table top z = 0 is the
workspace's lower face, so the table itself leaves no crossing inside the grid except where
noise lifts it.

**Object.** Object points are surface points higher than ``min_height`` above the table top
z = 0 (one voxel, but at least 15 mm: the dex noise lifts parts of the fused table top by up
to about 12 mm), restricted to the largest 8-connected cluster of occupied (x, y) columns.
Their axis-aligned box is the object's bounding box; since the band just above the table is
cut away and the object rests on the table, the box's lower z is the table top. The pose
f(V) = (x, y, z, yaw): the centroid of the object points and the angle of the principal axis
of their (x, y) coordinates, yaw in [-pi/2, pi/2) (a principal axis has no direction, so yaw
is defined modulo pi). The centroid is that of the *visible surface*, so its z lies above the
object's half height (the top face is seen, the bottom is not).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from simulators.grasping.perception.camera import CameraIntrinsics, check_extrinsic

__all__ = [
    "TSDFVolume",
    "NoObjectError",
    "tsdf_from_depth",
    "check_depths",
    "MIN_OBJECT_HEIGHT",
    "WORKSPACE_SIZE",
    "WORKSPACE_ORIGIN",
]

#: The workspace cube every TSDF of the package covers by default: side (m) and lower corner
#: in the world frame (table top at z = 0).
WORKSPACE_SIZE = 0.30
WORKSPACE_ORIGIN = (-0.15, -0.15, 0.0)

#: Object points must lie at least this far (metres) above the table top (see object_points).
MIN_OBJECT_HEIGHT = 0.015
_MILLIMETRE_MEDIAN = 10.0  # a median depth above 10 "metres" is almost surely in millimetres


class NoObjectError(ValueError):
    """The TSDF shows no object (too few surface points above the table)."""


class TSDFVolume:
    """A truncated signed distance grid over a cube of side ``size`` with corner ``origin``.

    Args:
        grid: (N, N, N) values in [-1, 1], indexed [x, y, z], 1.0 = free or unobserved.
        size: side l of the cube in metres.
        origin: (3,) world coordinates of the cube's lower corner.
        table_height: z of the table top in the world frame (0 in this package).

    Raises:
        ValueError: the grid is not cubic 3-D, has NaN/inf, or has values outside [-1, 1].
    """

    def __init__(
        self,
        grid: np.ndarray,
        size: float = WORKSPACE_SIZE,
        origin: Sequence[float] = WORKSPACE_ORIGIN,
        table_height: float = 0.0,
    ) -> None:
        grid = np.asarray(grid)
        if grid.ndim != 3 or len(set(grid.shape)) != 1:
            raise ValueError(f"grid must have shape (N, N, N), got {grid.shape}")
        if not np.issubdtype(grid.dtype, np.number):
            raise ValueError(f"grid must hold numbers, got dtype {grid.dtype}")
        bad = ~np.isfinite(grid)
        if bad.any():
            raise ValueError(f"grid has {int(bad.sum())} NaN or infinite values")
        if grid.min() < -1.0 - 1e-4 or grid.max() > 1.0 + 1e-4:
            raise ValueError(
                f"grid values must lie in [-1, 1] (SDF divided by the truncation distance), "
                f"got [{grid.min():.3g}, {grid.max():.3g}]"
            )
        if not (size > 0 and np.isfinite(size)):
            raise ValueError(f"size must be finite and > 0, got {size}")
        origin_arr = np.asarray(origin, dtype=np.float64)
        if origin_arr.shape != (3,) or not np.all(np.isfinite(origin_arr)):
            raise ValueError(f"origin must be 3 finite numbers, got {origin}")
        if not np.isfinite(table_height):
            raise ValueError(f"table_height must be finite, got {table_height}")
        self.grid = np.clip(grid, -1.0, 1.0).astype(np.float32)
        self.size = float(size)
        self.origin = origin_arr
        self.table_height = float(table_height)

    @classmethod
    def from_grid(
        cls,
        grid: np.ndarray,
        size: float = WORKSPACE_SIZE,
        origin: Sequence[float] = WORKSPACE_ORIGIN,
    ) -> TSDFVolume:
        """Wrap a user's own TSDF grid after validating it (see the class for the convention)."""
        return cls(grid, size, origin)

    @property
    def resolution(self) -> int:
        """N, the number of voxels along each axis."""
        return int(self.grid.shape[0])

    @property
    def voxel_size(self) -> float:
        """Edge length l / N of a voxel in metres."""
        return self.size / self.resolution

    def voxel_centres(self) -> np.ndarray:
        """(N, N, N, 3) float64 world coordinates of the voxel centres."""
        c = (np.arange(self.resolution) + 0.5) * self.voxel_size
        grid = np.stack(np.meshgrid(c, c, c, indexing="ij"), axis=-1)
        return grid + self.origin

    def point_cloud(self) -> np.ndarray:
        """(P, 3) float64 world-frame surface points: the zero crossings along the grid axes."""
        g = self.grid.astype(np.float64)
        points = []
        for axis in range(3):
            a = np.moveaxis(g, axis, 0)[:-1]
            b = np.moveaxis(g, axis, 0)[1:]
            crossing = (np.sign(a) != np.sign(b)) & (np.abs(a - b) < 1.0) & (a != b)
            idx = np.argwhere(crossing)  # rows: (index along axis, other two indices)
            if len(idx) == 0:
                continue
            fa, fb = a[crossing], b[crossing]
            frac = fa / (fa - fb)
            coords = np.empty((len(idx), 3))
            others = [d for d in range(3) if d != axis]
            coords[:, axis] = idx[:, 0] + frac
            coords[:, others[0]] = idx[:, 1]
            coords[:, others[1]] = idx[:, 2]
            points.append(coords)
        if not points:
            return np.zeros((0, 3))
        ijk = np.concatenate(points)
        return self.origin + (ijk + 0.5) * self.voxel_size

    def object_points(
        self, min_height: float | None = None, largest_cluster: bool = True
    ) -> np.ndarray:
        """(P, 3) float64 surface points of the object: above the table band, one cluster.

        Args:
            min_height: metres above the table top a point must exceed (default
                ``max(voxel_size, MIN_OBJECT_HEIGHT)``: one voxel, but at least 15 mm, because
                the dex noise lifts parts of the fused table top by up to about 12 mm).
            largest_cluster: keep only the largest 8-connected group of grid columns (x, y)
                holding such points, dropping isolated bumps of a noisy table.
        """
        h = max(self.voxel_size, MIN_OBJECT_HEIGHT) if min_height is None else float(min_height)
        if not np.isfinite(h):
            raise ValueError(f"min_height must be finite, got {min_height}")
        points = self.point_cloud()
        points = points[points[:, 2] > self.table_height + h]
        if largest_cluster and len(points):
            points = points[self._largest_column_cluster(points)]
        return points

    def _largest_column_cluster(self, points: np.ndarray) -> np.ndarray:
        """Boolean mask of the points in the largest 8-connected cluster of (x, y) columns."""
        from scipy import ndimage

        n = self.resolution
        ij = np.clip(((points[:, :2] - self.origin[:2]) / self.voxel_size).astype(int), 0, n - 1)
        occupied = np.zeros((n, n), dtype=bool)
        occupied[ij[:, 0], ij[:, 1]] = True
        labels, count = ndimage.label(occupied, structure=np.ones((3, 3)))
        if count <= 1:
            return np.ones(len(points), dtype=bool)
        point_labels = labels[ij[:, 0], ij[:, 1]]
        sizes = np.bincount(point_labels, minlength=count + 1)
        sizes[0] = 0
        return point_labels == np.argmax(sizes)

    def _require_object_points(self, min_height: float | None) -> np.ndarray:
        points = self.object_points(min_height)
        if len(points) < 3:
            raise NoObjectError(
                f"the TSDF holds no object: {len(points)} surface points above the table "
                f"(empty scene, object outside the workspace, or depth images that miss it)"
            )
        return points

    def object_bbox(self, min_height: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The object's axis-aligned bounding box from its surface points.

        The lower z is the table top (the object rests on it; the band just above the table
        is not part of the object points).

        Returns:
            low (3,) and high (3,) float64 world coordinates.

        Raises:
            ValueError: no object points.
        """
        points = self._require_object_points(min_height)
        low, high = points.min(axis=0), points.max(axis=0)
        low[2] = self.table_height
        return low, high

    def object_pose(self, min_height: float | None = None) -> np.ndarray:
        """f(V) = (x, y, z, yaw) float32: centroid of the object points and principal-axis yaw.

        yaw is the direction of the largest-variance axis of the points' (x, y) coordinates,
        in [-pi/2, pi/2).

        Raises:
            ValueError: no object points.
        """
        points = self._require_object_points(min_height)
        centroid = points.mean(axis=0)
        xy = points[:, :2] - centroid[:2]
        cov = xy.T @ xy / len(xy)
        eigvals, eigvecs = np.linalg.eigh(cov)
        major = eigvecs[:, np.argmax(eigvals)]
        yaw = np.arctan2(major[1], major[0])
        yaw = (yaw + np.pi / 2.0) % np.pi - np.pi / 2.0
        return np.array([*centroid, yaw], dtype=np.float32)


def check_depths(depths: np.ndarray | Sequence[np.ndarray], depth_unit: str = "m") -> np.ndarray:
    """Validate depth images and return them in metres as (V, H, W) float32.

    Args:
        depths: (V, H, W) or (H, W) array, or a list of (H, W) images; 0 = no measurement.
        depth_unit: "m" or "mm", the unit of the values given.

    Raises:
        ValueError: unknown unit, wrong shape, NaN/inf or negative values, or values whose
            magnitude contradicts the unit (median above 10 with "m", below 10 with "mm").
    """
    if depth_unit not in ("m", "mm"):
        raise ValueError(f"depth_unit must be 'm' or 'mm', got {depth_unit!r}")
    try:
        arr = np.asarray(depths, dtype=np.float32)
    except ValueError as error:
        raise ValueError(f"depths: the images must all have the same shape ({error})") from None
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[1] == 0 or arr.shape[2] == 0:
        raise ValueError(f"depths must have shape (V, H, W) or (H, W), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        i = int(np.argmax(~np.isfinite(arr).all(axis=(1, 2))))
        raise ValueError(
            f"depths[{i}] has {int((~np.isfinite(arr[i])).sum())} NaN or infinite values; "
            f"mark pixels without a measurement with 0"
        )
    if arr.min() < 0:
        i = int(np.argmin(arr.min(axis=(1, 2))))
        raise ValueError(f"depths[{i}] has negative values (min {arr[i].min():.4g})")
    sample = arr[:, ::4, ::4]  # the unit check needs a typical value, not every pixel
    valid = sample[sample > 0]
    if valid.size == 0:
        valid = arr[arr > 0]
    if valid.size:
        median = float(np.median(valid))
        if depth_unit == "m" and median > _MILLIMETRE_MEDIAN:
            raise ValueError(
                f"depths look like millimetres (median {median:.4g}) but depth_unit='m'; "
                f"pass depth_unit='mm' or divide by 1000"
            )
        if depth_unit == "mm" and median < _MILLIMETRE_MEDIAN:
            raise ValueError(
                f"depths look like metres (median {median:.4g}) but depth_unit='mm'; "
                f"pass depth_unit='m'"
            )
    if depth_unit == "mm":
        arr = arr / np.float32(1000.0)
    return arr


def _as_intrinsics(intrinsics: CameraIntrinsics | np.ndarray, height: int, width: int):
    if isinstance(intrinsics, CameraIntrinsics):
        if (intrinsics.height, intrinsics.width) != (height, width):
            raise ValueError(
                f"intrinsics are for {intrinsics.width} x {intrinsics.height} images but the "
                f"depth images are {width} x {height}"
            )
        return intrinsics
    k = np.asarray(intrinsics, dtype=np.float64)
    if k.shape != (3, 3) or not np.all(np.isfinite(k)):
        raise ValueError(
            f"intrinsics must be a CameraIntrinsics or a finite (3, 3) matrix, got shape {k.shape}"
        )
    # Only fx, fy, cx, cy are used: a skew, or a last row other than (0, 0, 1), would be
    # silently dropped, so such a K is refused rather than misread.
    if k[0, 1] != 0 or k[1, 0] != 0 or k[2, 0] != 0 or k[2, 1] != 0 or k[2, 2] != 1:
        raise ValueError(
            "intrinsics: a (3, 3) K must read [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew, "
            f"last row (0, 0, 1)), got {k.tolist()}"
        )
    return CameraIntrinsics(width, height, k[0, 0], k[1, 1], k[0, 2], k[1, 2])


def tsdf_from_depth(
    depths: np.ndarray | Sequence[np.ndarray],
    intrinsics: CameraIntrinsics | np.ndarray,
    extrinsics: np.ndarray | Sequence[np.ndarray],
    size: float = WORKSPACE_SIZE,
    resolution: int = 40,
    origin: Sequence[float] = WORKSPACE_ORIGIN,
    depth_unit: str = "m",
    truncation: float | None = None,
    max_depth: float = 3.0,
) -> TSDFVolume:
    """Fuse depth images into a TSDF over the cube [origin, origin + size] with Open3D.

    Args:
        depths: V depth images, (V, H, W) or list of (H, W); 0 = no measurement.
        intrinsics: a CameraIntrinsics for all views, or a (3, 3) matrix K.
        extrinsics: V world -> camera transforms (4, 4), OpenCV convention.
        size: side of the cube in metres (0.30, the workspace).
        resolution: N voxels per side (40 for the network, 120 for finer uses).
        origin: (3,) lower corner of the cube in the world frame.
        depth_unit: "m" or "mm", the unit of ``depths`` (checked against the values).
        truncation: truncation distance t in metres (default 4 voxels, as VGN).
        max_depth: depths beyond this many metres are ignored.

    Returns:
        TSDFVolume with grid (N, N, N) float32 (see the module for the convention).
    """
    import open3d as o3d

    arr = check_depths(depths, depth_unit)
    n_views, height, width = arr.shape
    intr = _as_intrinsics(intrinsics, height, width)
    exts = np.asarray(extrinsics, dtype=np.float64)
    if exts.ndim == 2:
        exts = exts[None]
    if exts.ndim != 3 or exts.shape[1:] != (4, 4):
        raise ValueError(f"extrinsics must have shape (V, 4, 4), got {exts.shape}")
    if len(exts) != n_views:
        raise ValueError(f"got {n_views} depth images but {len(exts)} extrinsics")
    for i, ext in enumerate(exts):
        check_extrinsic(ext, name=f"extrinsics[{i}]")
    if (
        isinstance(resolution, bool)
        or not isinstance(resolution, (int, np.integer))
        or int(resolution) < 2
    ):
        raise ValueError(f"resolution must be an integer >= 2, got {resolution!r}")
    if not (size > 0 and np.isfinite(size)):
        raise ValueError(f"size must be finite and > 0, got {size}")
    if not max_depth > 0:
        raise ValueError(f"max_depth must be > 0 (metres), got {max_depth}")
    origin_arr = np.asarray(origin, dtype=np.float64)
    if origin_arr.shape != (3,) or not np.all(np.isfinite(origin_arr)):
        raise ValueError(f"origin must be 3 finite numbers, got {origin}")
    voxel = size / int(resolution)
    trunc = 4.0 * voxel if truncation is None else float(truncation)
    if not trunc > 0:
        raise ValueError(f"truncation must be > 0, got {truncation}")

    volume = o3d.pipelines.integration.UniformTSDFVolume(
        length=float(size),
        resolution=int(resolution),
        sdf_trunc=trunc,
        color_type=o3d.pipelines.integration.TSDFVolumeColorType.NoColor,
        origin=origin_arr.reshape(3, 1),
    )
    camera = o3d.camera.PinholeCameraIntrinsic(width, height, intr.fx, intr.fy, intr.cx, intr.cy)
    color = o3d.geometry.Image(np.zeros((height, width, 3), dtype=np.uint8))
    for depth, ext in zip(arr, exts, strict=True):
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            color,
            o3d.geometry.Image(np.ascontiguousarray(depth)),
            depth_scale=1.0,
            depth_trunc=float(max_depth),
            convert_rgb_to_intensity=False,
        )
        volume.integrate(rgbd, camera, ext)
    tsdf_weight = np.asarray(volume.extract_volume_tsdf()).reshape(
        resolution, resolution, resolution, 2
    )
    grid = np.where(tsdf_weight[..., 1] > 0, tsdf_weight[..., 0], 1.0)
    return TSDFVolume(grid.astype(np.float32), size, origin)
