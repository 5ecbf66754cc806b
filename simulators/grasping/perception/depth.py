"""Depth images: pybullet's TinyRenderer, Open3D ray casting, and the "dex" depth noise.

Both renderers return *z-depth* (distance along the optical axis, the quantity a RealSense
reports and TSDF fusion expects) in metres as (H, W) float32, 0 where nothing is hit.

**pybullet.** ``getCameraImage`` with ``ER_TINY_RENDERER``. The OpenCV extrinsic T_cw is turned
into an OpenGL view matrix by flipping the camera's y and z axes, diag(1, -1, -1, 1) T_cw, and
the intrinsics into the OpenGL projection

    P = [[2 fx / W, 0, 1 - 2 cx' / W, 0], [0, 2 fy / H, 2 cy' / H - 1, 0],
         [0, 0, -(f + n) / (f - n), -2 f n / (f - n)], [0, 0, -1, 0]],

with cx' = cx and cy' = cy + 1: TinyRenderer samples image pixel (u, v) (OpenCV pixel centres
at integers, row 0 at the top) at window coordinates (u, H - v), which we measured against ray
casting (with these offsets the two renderers agree to 0.0 mm median on tilted planes; half a
pixel off gives 0.35 mm). The returned z-buffer b in [0, 1] maps to metric depth by inverting P:

    z = f n / (f - (f - n) b),

with near plane n = 0.1 m and far plane f = 2.0 m by default; pixels with b >= 1 (background)
or z >= f are set to 0 ("no measurement").

**Open3D ray casting.** One ray per pixel from the camera centre through the pixel,
direction R^T (K^-1 (u, v, 1)^T); because the direction's component along the optical axis is
1, the hit distance t of ``RaycastingScene.cast_rays`` *is* the z-depth. Misses (t = inf) are 0.

**Dex noise** (Mahler et al. 2017, as used by GIGA, Jiang et al. 2021): an image is multiplied
by one gamma-distributed factor, a ~ Gamma(shape=1000, scale=0.001) (mean 1, std 0.0316), and
with probability 0.5 a smooth additive field is added: i.i.d. N(0, 0.005^2) metres on a grid
at a quarter of the resolution, upsampled bilinearly to (H, W). Pixels without measurement (0)
stay 0.
"""

from __future__ import annotations

import numpy as np

from simulators.grasping.perception.camera import CameraIntrinsics, camera_centre, check_extrinsic

__all__ = [
    "DEFAULT_RENDERER",
    "NEAR",
    "FAR",
    "render_depth_pybullet",
    "render_depth_raycast",
    "RaycastRenderer",
    "render_depths",
    "add_dex_noise",
    "box_mesh",
    "transform_mesh",
]

#: The renderer used by default. benchmarks/render_speed.py finds the two renderers' images
#: identical (median |difference| 0.0002 mm, all pixels within 2 mm) and Open3D ray casting
#: cheaper per core: 21-27 vs 28-33 ms CPU per 640 x 480 image on training scenes and on a
#: 10k-triangle mesh, a tie (31 ms) on a 64-sided cylinder of sliver triangles; it also
#: spreads one image over all free cores and needs no visual shapes in pybullet.
DEFAULT_RENDERER = "raycast"
#: Near and far clipping planes (metres) of the pybullet camera.
NEAR = 0.1
FAR = 2.0

_OPENCV_TO_OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])
# rays per (intrinsics, extrinsics bytes); read-only once built, shared by all renderers
_RAY_CACHE: dict[tuple, np.ndarray] = {}


def _opengl_projection(intr: CameraIntrinsics, near: float, far: float) -> np.ndarray:
    w, h = float(intr.width), float(intr.height)
    cx, cy = intr.cx, intr.cy + 1.0
    return np.array(
        [
            [2.0 * intr.fx / w, 0.0, 1.0 - 2.0 * cx / w, 0.0],
            [0.0, 2.0 * intr.fy / h, 2.0 * cy / h - 1.0, 0.0],
            [0.0, 0.0, -(far + near) / (far - near), -2.0 * far * near / (far - near)],
            [0.0, 0.0, -1.0, 0.0],
        ]
    )


def render_depth_pybullet(
    client_id: int,
    intrinsics: CameraIntrinsics,
    extrinsic: np.ndarray,
    near: float = NEAR,
    far: float = FAR,
) -> np.ndarray:
    """Render a z-depth image of a pybullet world with the TinyRenderer.

    Args:
        client_id: pybullet physics client id (e.g. from ``pybullet.connect(pybullet.DIRECT)``).
        intrinsics: the camera intrinsics (image size W x H).
        extrinsic: (4, 4) world -> camera transform, OpenCV convention.
        near, far: clipping planes in metres (0 < near < far).

    Returns:
        (H, W) float32 depth in metres along the optical axis, 0 where nothing is seen.
    """
    import pybullet

    ext = check_extrinsic(extrinsic)
    if not 0.0 < near < far:
        raise ValueError(f"render_depth_pybullet: need 0 < near < far, got {near}, {far}")
    view = _OPENCV_TO_OPENGL @ ext
    proj = _opengl_projection(intrinsics, near, far)
    out = pybullet.getCameraImage(
        intrinsics.width,
        intrinsics.height,
        viewMatrix=view.flatten(order="F").tolist(),
        projectionMatrix=proj.flatten(order="F").tolist(),
        renderer=pybullet.ER_TINY_RENDERER,
        flags=pybullet.ER_NO_SEGMENTATION_MASK,
        physicsClientId=client_id,
    )
    zbuf = np.asarray(out[3], dtype=np.float64).reshape(intrinsics.height, intrinsics.width)
    depth = far * near / (far - (far - near) * zbuf)
    depth[(zbuf >= 1.0) | (depth >= far * (1.0 - 1e-4))] = 0.0
    return depth.astype(np.float32)


def _check_meshes(meshes: list) -> list[tuple[np.ndarray, np.ndarray]]:
    if len(meshes) == 0:
        raise ValueError("meshes: need at least one (vertices, faces) pair")
    checked = []
    for m, mesh in enumerate(meshes):
        vertices, faces = mesh
        vertices = np.asarray(vertices, dtype=np.float64)
        faces = np.asarray(faces)
        if vertices.ndim != 2 or vertices.shape[1] != 3:
            raise ValueError(f"meshes[{m}]: vertices must have shape (V, 3), got {vertices.shape}")
        if faces.ndim != 2 or faces.shape[1] != 3:
            raise ValueError(f"meshes[{m}]: faces must have shape (F, 3), got {faces.shape}")
        if not np.all(np.isfinite(vertices)):
            raise ValueError(f"meshes[{m}]: vertices have NaN or infinite entries")
        if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
            raise ValueError(f"meshes[{m}]: faces index outside [0, {len(vertices)})")
        checked.append((vertices, faces.astype(np.int64)))
    return checked


class RaycastRenderer:
    """Open3D ray casting of a fixed set of world-frame triangle meshes, built once.

    The bounding volume hierarchy is built at construction; each ``render`` call then only
    casts rays, so many views (and many scenes sharing static geometry) are cheap.

    Args:
        meshes: list of (vertices (V, 3) float64 world frame, faces (F, 3) int) pairs.
        nthreads: threads used by Open3D (0 = all available).
    """

    def __init__(self, meshes: list, nthreads: int = 0) -> None:
        import open3d as o3d

        self._o3d = o3d
        self.nthreads = int(nthreads)
        self.scene = o3d.t.geometry.RaycastingScene()
        for vertices, faces in _check_meshes(meshes):
            self.scene.add_triangles(
                o3d.core.Tensor(vertices.astype(np.float32)),
                o3d.core.Tensor(faces.astype(np.uint32)),
            )
        self._pixel_cache: dict[CameraIntrinsics, np.ndarray] = {}

    def _camera_rays(self, intr: CameraIntrinsics) -> np.ndarray:
        """(H, W, 3) ray directions in the camera frame with unit z component."""
        if intr not in self._pixel_cache:
            u, v = np.meshgrid(np.arange(intr.width), np.arange(intr.height))
            dirs = np.stack(
                [(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u, float)], -1
            )
            self._pixel_cache[intr] = dirs.astype(np.float32)
        return self._pixel_cache[intr]

    def render_many(self, intrinsics: CameraIntrinsics, extrinsics: list) -> np.ndarray:
        """Depth images of all views in one ray-casting call.

        Args:
            intrinsics: the camera intrinsics shared by the views.
            extrinsics: V (4, 4) world -> camera transforms (OpenCV convention).

        Returns:
            (V, H, W) float32 z-depth in metres, 0 where no surface is hit.
        """
        rays = self._rays(intrinsics, extrinsics)
        hits = self.scene.cast_rays(self._o3d.core.Tensor.from_numpy(rays), nthreads=self.nthreads)
        depth = hits["t_hit"].numpy()
        depth[~np.isfinite(depth)] = 0.0
        return depth

    def _rays(self, intrinsics: CameraIntrinsics, extrinsics: list) -> np.ndarray:
        """(V, H, W, 6) float32 rays (origin, direction), cached across renderers (a few
        camera sets) because a simulator renders every scene from the same trajectory."""
        exts = [check_extrinsic(e, name=f"extrinsics[{i}]") for i, e in enumerate(extrinsics)]
        key = (intrinsics, np.stack(exts).tobytes())
        if key in _RAY_CACHE:
            return _RAY_CACHE[key]
        dirs_c = self._camera_rays(intrinsics)
        rays = np.empty((len(exts), intrinsics.height, intrinsics.width, 6), np.float32)
        for i, ext in enumerate(exts):
            rays[i, ..., :3] = camera_centre(ext)
            rays[i, ..., 3:] = dirs_c @ ext[:3, :3].astype(np.float32)  # R^T d for each pixel
        if len(_RAY_CACHE) >= 2:  # one camera set at 640 x 480 is 44 MB of rays
            _RAY_CACHE.pop(next(iter(_RAY_CACHE)))
        _RAY_CACHE[key] = rays
        return rays

    def render(self, intrinsics: CameraIntrinsics, extrinsic: np.ndarray) -> np.ndarray:
        """(H, W) float32 z-depth in metres of one view (see ``render_many``)."""
        return self.render_many(intrinsics, [extrinsic])[0]


def render_depth_raycast(
    meshes: list, intrinsics: CameraIntrinsics, extrinsic: np.ndarray
) -> np.ndarray:
    """Render a z-depth image of world-frame meshes by Open3D ray casting.

    Builds a ``RaycastRenderer`` each call; keep one renderer for many views instead.

    Args:
        meshes: list of (vertices (V, 3) float64 world frame, faces (F, 3) int) pairs.
        intrinsics: the camera intrinsics.
        extrinsic: (4, 4) world -> camera transform, OpenCV convention.

    Returns:
        (H, W) float32 depth in metres along the optical axis, 0 where nothing is hit.
    """
    return RaycastRenderer(meshes).render(intrinsics, extrinsic)


def _upsample_bilinear(field: np.ndarray, height: int, width: int) -> np.ndarray:
    """Bilinear resampling of a (h, w) grid to (height, width), pixel centres aligned."""
    h, w = field.shape

    def axis(n_out: int, n_in: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x = np.clip((np.arange(n_out) + 0.5) * n_in / n_out - 0.5, 0.0, n_in - 1.0)
        i0 = np.minimum(np.floor(x).astype(np.int64), n_in - 1)
        i1 = np.minimum(i0 + 1, n_in - 1)
        return i0, i1, x - i0

    r0, r1, fr = axis(height, h)
    c0, c1, fc = axis(width, w)
    top = field[r0][:, c0] * (1.0 - fc) + field[r0][:, c1] * fc
    bottom = field[r1][:, c0] * (1.0 - fc) + field[r1][:, c1] * fc
    return top * (1.0 - fr[:, None]) + bottom * fr[:, None]


def _check_dex_parameters(shape, scale, sigma, probability, downsample) -> None:
    whole = isinstance(downsample, (int, np.integer)) and not isinstance(downsample, bool)
    for name, value, ok, need in (
        ("gamma_shape", shape, np.isfinite(shape) and shape > 0, "finite and > 0"),
        ("gamma_scale", scale, np.isfinite(scale) and scale > 0, "finite and > 0"),
        ("field_sigma", sigma, np.isfinite(sigma) and sigma >= 0, "finite and >= 0"),
        ("field_probability", probability, 0.0 <= probability <= 1.0, "in [0, 1]"),
        ("field_downsample", downsample, whole and downsample >= 1, "an integer >= 1"),
    ):
        if not ok:
            raise ValueError(f"add_dex_noise: {name} must be {need}, got {value!r}")


def add_dex_noise(
    depth: np.ndarray,
    rng: np.random.Generator,
    gamma_shape: float = 1000.0,
    gamma_scale: float = 0.001,
    field_sigma: float = 0.005,
    field_probability: float = 0.5,
    field_downsample: int = 4,
) -> np.ndarray:
    """Apply the "dex" depth noise model (one draw per image).

    Args:
        depth: (H, W) or (V, H, W) depth in metres, 0 = no measurement.
        rng: numpy random Generator (the only source of randomness; same seed, same noise).
        gamma_shape, gamma_scale: the multiplicative factor a ~ Gamma(shape, scale).
        field_sigma: standard deviation in metres of the additive field.
        field_probability: probability that an image receives the additive field.
        field_downsample: the field is drawn at (H // d, W // d) and upsampled bilinearly.

    Returns:
        a new float32 array of the same shape; zeros stay zero, other pixels stay >= 0.
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"add_dex_noise: rng must be a numpy.random.Generator, got {type(rng)}")
    params = (gamma_shape, gamma_scale, field_sigma, field_probability, field_downsample)
    _check_dex_parameters(*params)
    depth = np.asarray(depth)
    if depth.ndim == 3:
        return np.stack([add_dex_noise(d, rng, *params) for d in depth])
    if depth.ndim != 2:
        raise ValueError(
            f"add_dex_noise: depth must have shape (H, W) or (V, H, W), got {depth.shape}"
        )
    if not np.all(np.isfinite(depth)) or (depth.size and depth.min() < 0):
        raise ValueError("add_dex_noise: depth must be finite and >= 0 (0 = no measurement)")
    height, width = depth.shape
    valid = depth > 0
    noisy = depth.astype(np.float32) * np.float32(rng.gamma(gamma_shape, gamma_scale))
    if rng.random() < field_probability:
        small = rng.normal(
            0.0,
            field_sigma,
            size=(max(height // field_downsample, 1), max(width // field_downsample, 1)),
        )
        noisy += _upsample_bilinear(small.astype(np.float32), height, width)
    np.maximum(noisy, 0.0, out=noisy)
    noisy[~valid] = 0.0
    return noisy


def box_mesh(
    half_extents: np.ndarray, transform: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Triangle mesh of a box centred at the origin, optionally moved by a (4, 4) transform.

    Args:
        half_extents: (3,) half sizes in metres.
        transform: (4, 4) pose of the box in the world (default identity).

    Returns:
        vertices (8, 3) float64 and faces (12, 3) int64, outward-facing triangles.
    """
    half = np.asarray(half_extents, dtype=np.float64)
    if half.shape != (3,) or not np.all(np.isfinite(half)) or np.any(half <= 0):
        raise ValueError(f"box_mesh: half_extents must be 3 finite numbers > 0, got {half_extents}")
    hx, hy, hz = half
    corners = np.array(
        [[sx * hx, sy * hy, sz * hz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
    )
    faces = np.array(
        [
            [0, 1, 3],
            [0, 3, 2],
            [4, 6, 7],
            [4, 7, 5],
            [0, 4, 5],
            [0, 5, 1],
            [2, 3, 7],
            [2, 7, 6],
            [0, 2, 6],
            [0, 6, 4],
            [1, 5, 7],
            [1, 7, 3],
        ],
        dtype=np.int64,
    )
    return transform_mesh(corners, faces, transform)


def transform_mesh(
    vertices: np.ndarray, faces: np.ndarray, transform: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Apply a (4, 4) rigid transform to (V, 3) vertices; faces are returned unchanged."""
    vertices = np.asarray(vertices, dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"transform_mesh: vertices must have shape (V, 3), got {vertices.shape}")
    if transform is not None:
        t = np.asarray(transform, dtype=np.float64)
        if t.shape != (4, 4) or not np.all(np.isfinite(t)):
            raise ValueError(f"transform_mesh: transform must be a finite (4, 4) matrix, got {t}")
        vertices = vertices @ t[:3, :3].T + t[:3, 3]
    return vertices, np.asarray(faces, dtype=np.int64)


def render_depths(
    intrinsics: CameraIntrinsics,
    extrinsics: list,
    meshes: list | None = None,
    client_id: int | None = None,
    renderer: str | None = None,
) -> np.ndarray:
    """Depth images of all views with the chosen renderer.

    Args:
        intrinsics: the camera intrinsics.
        extrinsics: V world -> camera transforms (4, 4).
        meshes: world-frame (vertices, faces) pairs (needed by "raycast"), or a
            ``RaycastRenderer`` already built for the scene.
        client_id: pybullet client (needed by "pybullet").
        renderer: "raycast" or "pybullet" (default ``DEFAULT_RENDERER``).

    Returns:
        (V, H, W) float32 z-depth in metres, 0 = no measurement.
    """
    renderer = DEFAULT_RENDERER if renderer is None else renderer
    if len(extrinsics) == 0:
        raise ValueError("render_depths: extrinsics is empty; need at least one view")
    if renderer == "raycast":
        if meshes is None:
            raise ValueError("render_depths: renderer='raycast' needs meshes")
        caster = meshes if isinstance(meshes, RaycastRenderer) else RaycastRenderer(meshes)
        return caster.render_many(intrinsics, extrinsics)
    if renderer == "pybullet":
        if client_id is None:
            raise ValueError("render_depths: renderer='pybullet' needs client_id")
        return np.stack([render_depth_pybullet(client_id, intrinsics, e) for e in extrinsics])
    raise ValueError(f"renderer must be 'raycast' or 'pybullet', got {renderer!r}")
