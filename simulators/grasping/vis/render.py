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
        fov: vertical field of view in degrees.
    """
    view = pb.computeViewMatrix(
        list(map(float, eye)), list(map(float, target)), [0, 0, 1], physicsClientId=client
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
