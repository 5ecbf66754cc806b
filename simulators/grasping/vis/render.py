"""RGB pictures of a pybullet client with its TinyRenderer (CPU, no display): the one camera
call that the pictures of a grasp (``vis.grasp``) and of the arm (``vis.arm``) share."""

from __future__ import annotations

import numpy as np
import pybullet as pb

__all__ = ["render_rgb"]


def render_rgb(
    client: int, eye, target, width: int = 640, height: int = 480, fov: float = 45.0
) -> np.ndarray:
    """RGB image (H, W, 3) uint8 of a pybullet client, camera at ``eye`` looking at ``target``.

    Args:
        client: pybullet client id.
        eye, target: camera position and the point it looks at, (3,) in S, metres.
        width, height: image size in pixels.
        fov: vertical field of view in degrees, in (0, 180).

    Raises:
        ValueError: a size that is not a positive integer, a field of view outside (0, 180),
            an eye or target that is not 3 finite numbers, or an eye on the target or straight
            above or below it (the camera's up vector, +z, would be its viewing direction).
    """
    for name, value in (("width", width), ("height", height)):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
            raise ValueError(f"render_rgb: {name} must be a positive integer, got {value!r}")
    if not 0.0 < float(fov) < 180.0:
        raise ValueError(f"render_rgb: fov must be in (0, 180) degrees, got {fov!r}")
    points = {}
    for name, value in (("eye", eye), ("target", target)):
        point = np.asarray(value, dtype=np.float64)
        if point.shape != (3,) or not np.isfinite(point).all():
            raise ValueError(f"render_rgb: {name} must be 3 finite numbers, got {value!r}")
        points[name] = point
    sight = points["target"] - points["eye"]
    if np.linalg.norm(sight[:2]) < 1e-9:
        raise ValueError(
            f"render_rgb: the camera at {points['eye'].tolist()} looks straight along z (or at "
            "its own position): move the eye sideways from the target"
        )
    view = pb.computeViewMatrix(
        points["eye"].tolist(), points["target"].tolist(), [0, 0, 1], physicsClientId=client
    )
    proj = pb.computeProjectionMatrixFOV(fov, width / height, 0.02, 5.0, physicsClientId=client)
    _, _, rgba, _, _ = pb.getCameraImage(
        width,
        height,
        view,
        proj,
        renderer=pb.ER_TINY_RENDERER,
        shadow=0,
        lightDirection=[1.0, -0.5, 2.0],
        physicsClientId=client,
    )
    return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[..., :3]
