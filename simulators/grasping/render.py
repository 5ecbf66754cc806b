"""Pictures of a grasp: the scene with the hand where a trial left it, as a PNG.

``render_grasp`` runs one trial of the grasp h in the scene's world, leaves the hand closed on
the object (lifted, for a success), and renders RGB images with pybullet's TinyRenderer (CPU,
no display) from two virtual cameras looking at the object; matplotlib (Agg backend) lays them
out with the outcome in the title and writes the PNG.
"""

from __future__ import annotations

import os

import numpy as np
import pybullet as pb

from .simulator import GraspSimulator, Scene, check_grasps
from .trial import Outcome

__all__ = ["render_rgb", "render_grasp"]


def render_rgb(client: int, eye, target, width: int = 640, height: int = 480,
               fov: float = 45.0) -> np.ndarray:
    """RGB image (H, W, 3) uint8 of a pybullet client, camera at ``eye`` looking at ``target``.

    Args:
        client: pybullet client id.
        eye, target: camera position and the point it looks at, (3,) in S, metres.
        width, height: image size in pixels.
        fov: vertical field of view in degrees.
    """
    view = pb.computeViewMatrix(list(map(float, eye)), list(map(float, target)), [0, 0, 1],
                                physicsClientId=client)
    proj = pb.computeProjectionMatrixFOV(fov, width / height, 0.02, 5.0, physicsClientId=client)
    _, _, rgba, _, _ = pb.getCameraImage(width, height, view, proj,
                                         renderer=pb.ER_TINY_RENDERER, shadow=0,
                                         lightDirection=[1.0, -0.5, 2.0],
                                         physicsClientId=client)
    return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[..., :3]


def render_grasp(sim: GraspSimulator, scene: Scene, h, path: str | os.PathLike,
                 width: int = 480, height: int = 360, distance: float = 0.7) -> Outcome:
    """Run grasp ``h`` in ``scene`` and write a PNG of the result.

    Args:
        sim: the simulator (its world is switched to ``scene``).
        scene: the scene.
        h: grasp (x, y, z, qw, qx, qy, qz), shape (7,).
        path: output PNG file.
        width, height: size of each of the two views in pixels.
        distance: camera distance from the object (m).

    Returns:
        the trial's ``Outcome`` (also printed in the picture's title).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    arr = check_grasps(h)
    if arr.shape[0] != 1:
        raise ValueError(f"render_grasp takes one grasp of shape (7,), got {arr.shape[0]}")
    world = sim.world(scene.latent)
    outcome = sim.trial.run(arr[0, :3], arr[0, 3:], scene.latent.tau, park=False)
    target = np.asarray(world.object_pose()[0], dtype=float) + np.array([0.0, 0.0, 0.05])
    images = []
    for azimuth in (np.pi / 4, -3 * np.pi / 4):
        offset = distance * np.array([np.cos(azimuth) * 0.8, np.sin(azimuth) * 0.8, 0.6])
        images.append(render_rgb(sim.client, target + offset, target, width, height))
    sim.trial.park()
    fig, axes = plt.subplots(1, 2, figsize=(2 * width / 100, height / 100 + 0.5), dpi=100)
    for ax, image in zip(axes, images, strict=True):
        ax.imshow(image)
        ax.set_axis_off()
    q = np.round(arr[0, 3:], 3).tolist()
    fig.suptitle(f"{scene.latent.object_name}  h = ({', '.join(f'{v:.3f}' for v in arr[0, :3])}"
                 f"; q = {q})  ->  {outcome.reason}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return outcome
