"""Pinhole cameras and the camera trajectory around the workspace.

A camera is a pinhole with intrinsic matrix

    K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]],

so that a point X_c = (X, Y, Z) in the camera frame (OpenCV convention: x right, y down, z
forward along the optical axis) lands on the pixel (u, v) = (fx X / Z + cx, fy Y / Z + cy),
pixel centres at integer coordinates. The *extrinsic* is the (4, 4) rigid transform
T_cw from the world frame S to the camera frame: X_c = R X_w + t.

The trajectory follows VGN / GIGA (Breyer et al. 2020, Jiang et al. 2021): ``num_views``
cameras evenly spaced in azimuth on a circle at polar angle ``theta`` (measured from the
vertical) and distance ``radius`` from the target point, all looking at the target. With the
defaults (radius 2 l, theta = pi / 6, l = 0.30 m, target = the workspace centre (0, 0, l/2))
every camera sits 0.67 m above the table, 0.30 m off-axis, and the workspace
[-l/2, l/2]^2 x [0, 0.8 l] lies inside every 640 x 480 image at any azimuth, at least 15 pixels
from the border (only the top corners of the cube, 0.30 m above the table, can leave it by
a couple of pixels).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["CameraIntrinsics", "camera_extrinsics", "look_at", "camera_centre", "check_extrinsic"]


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of a depth camera (defaults: a RealSense-like 640 x 480 camera, as VGN).

    Args:
        width: image width W in pixels.
        height: image height H in pixels.
        fx, fy: focal lengths in pixels.
        cx, cy: principal point in pixels (pixel centres at integer coordinates).
    """

    width: int = 640
    height: int = 480
    fx: float = 540.0
    fy: float = 540.0
    cx: float = 320.0
    cy: float = 240.0

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            value = getattr(self, name)
            if isinstance(value, bool) or not _is_whole(value):
                raise ValueError(f"CameraIntrinsics: {name} must be a whole number, got {value!r}")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ValueError(
                f"CameraIntrinsics: width and height must be positive, got "
                f"{self.width} x {self.height}"
            )
        if not (self.fx > 0 and self.fy > 0 and np.isfinite(self.fx) and np.isfinite(self.fy)):
            raise ValueError(
                f"CameraIntrinsics: fx and fy must be positive and finite, got fx={self.fx}, "
                f"fy={self.fy}"
            )
        if not (np.isfinite(self.cx) and np.isfinite(self.cy)):
            raise ValueError(
                f"CameraIntrinsics: cx and cy must be finite, got cx={self.cx}, cy={self.cy}"
            )

    def as_matrix(self) -> np.ndarray:
        """The (3, 3) float64 intrinsic matrix K."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )

    def scaled(self, factor: float) -> CameraIntrinsics:
        """The same camera at ``factor`` times the resolution (e.g. 0.5 for 320 x 240)."""
        return CameraIntrinsics(
            width=int(round(self.width * factor)),
            height=int(round(self.height * factor)),
            fx=self.fx * factor,
            fy=self.fy * factor,
            cx=(self.cx + 0.5) * factor - 0.5,
            cy=(self.cy + 0.5) * factor - 0.5,
        )


def _is_whole(value) -> bool:
    """Is ``value`` a number with no fractional part (640, 640.0, numpy integers)?"""
    if not isinstance(value, (int, float, np.integer, np.floating)):
        return False
    return bool(np.isfinite(value)) and float(value) == int(value)


def _point3(value, name: str) -> np.ndarray:
    """``value`` as a (3,) float64 array of finite numbers, or a ValueError naming it."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be 3 finite numbers, got {value!r}")
    return arr


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
    """World -> camera transform (OpenCV convention) of a camera at ``eye`` looking at ``target``.

    Args:
        eye: (3,) camera centre in the world frame.
        target: (3,) point on the optical axis.
        up: (3,) world direction that appears upwards in the image (default +z of S).

    Returns:
        (4, 4) float64 T_cw with rows of R = the camera axes (x right, y down, z forward).
    """
    eye = _point3(eye, "look_at: eye")
    target = _point3(target, "look_at: target")
    up = np.array([0.0, 0.0, 1.0]) if up is None else _point3(up, "look_at: up")
    if not np.linalg.norm(up) > 0:
        raise ValueError("look_at: up must not be the zero vector")
    forward = target - eye
    norm = np.linalg.norm(forward)
    if norm < 1e-9:
        raise ValueError("look_at: eye and target coincide")
    z = forward / norm
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        # Looking straight along `up`: any horizontal x axis will do; pick world +x's projection.
        x = np.cross(z, np.array([0.0, 1.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    rot = np.stack([x, y, z])  # rows: camera axes in world coordinates
    extrinsic = np.eye(4)
    extrinsic[:3, :3] = rot
    extrinsic[:3, 3] = -rot @ eye
    return extrinsic


def camera_extrinsics(
    num_views: int = 6,
    workspace_size: float = 0.30,
    radius: float | None = None,
    theta: float = np.pi / 6.0,
    target: tuple[float, float, float] | None = None,
    phi_offset: float = 0.0,
    arc: float = 2.0 * np.pi,
) -> list[np.ndarray]:
    """Camera poses on a circle above the table, all looking at the workspace (VGN/GIGA style).

    Camera i sits at spherical coordinates (radius, theta, phi_i) around ``target`` with
    phi_i = phi_offset + arc * i / num_views (a full circle by default; a smaller ``arc`` gives
    a partial arc as in GIGA's "packed" trajectory).

    Args:
        num_views: number of cameras (>= 1).
        workspace_size: side l of the workspace cube in metres.
        radius: distance from the target in metres (default 2 l).
        theta: polar angle from the vertical in radians (default pi / 6).
        target: (3,) point looked at (default (0, 0, l/2), the centre of the workspace cube;
            with the default radius and theta the cube up to 0.8 l projects inside 640 x 480).
        phi_offset: azimuth of the first camera in radians.
        arc: azimuth range covered by the cameras in radians.

    Returns:
        list of ``num_views`` (4, 4) float64 world -> camera transforms (OpenCV convention).
    """
    if isinstance(num_views, bool) or not _is_whole(num_views) or int(num_views) < 1:
        raise ValueError(
            f"camera_extrinsics: num_views must be a whole number >= 1, got {num_views}"
        )
    if not (workspace_size > 0 and np.isfinite(workspace_size)):
        raise ValueError(
            f"camera_extrinsics: workspace_size must be finite and > 0, got {workspace_size}"
        )
    radius = 2.0 * workspace_size if radius is None else float(radius)
    if not (radius > 0 and np.isfinite(radius)):
        raise ValueError(f"camera_extrinsics: radius must be finite and > 0, got {radius}")
    for name, value in (("theta", theta), ("phi_offset", phi_offset), ("arc", arc)):
        if not np.isfinite(value):
            raise ValueError(f"camera_extrinsics: {name} must be finite, got {value}")
    if target is None:
        centre = np.array([0.0, 0.0, workspace_size / 2.0])
    else:
        centre = np.asarray(target, dtype=np.float64)
    phis = phi_offset + arc * np.arange(int(num_views)) / int(num_views)
    poses = []
    for phi in phis:
        eye = centre + radius * np.array(
            [np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)]
        )
        poses.append(look_at(eye, centre))
    return poses


def check_extrinsic(extrinsic: np.ndarray, name: str = "extrinsic") -> np.ndarray:
    """Validate a (4, 4) rigid world -> camera transform; return it as float64.

    Raises:
        ValueError: not an array of numbers (ragged rows, text), wrong shape, non-finite
            entries, a rotation block that is not orthonormal
            with determinant +1, or a last row other than (0, 0, 0, 1).
    """
    try:
        ext = np.asarray(extrinsic, dtype=np.float64)
    except (ValueError, TypeError) as err:  # ragged rows, strings, None
        raise ValueError(f"{name} must be a (4, 4) array of numbers: {err}") from err
    if ext.shape != (4, 4):
        raise ValueError(f"{name} must have shape (4, 4), got {ext.shape}")
    if not np.all(np.isfinite(ext)):
        raise ValueError(f"{name} has NaN or infinite entries")
    rot = ext[:3, :3]
    if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-5) or np.linalg.det(rot) < 0:
        raise ValueError(f"{name}: the rotation block [:3, :3] is not a rotation matrix")
    if not np.allclose(ext[3], [0.0, 0.0, 0.0, 1.0]):
        raise ValueError(f"{name}: the last row must be (0, 0, 0, 1), got {ext[3]}")
    return ext


def camera_centre(extrinsic: np.ndarray) -> np.ndarray:
    """(3,) camera centre in the world frame, -R^T t, of a world -> camera transform."""
    ext = np.asarray(extrinsic, dtype=np.float64)
    return -ext[:3, :3].T @ ext[:3, 3]
