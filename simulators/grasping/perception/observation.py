"""``Scene``: one sampled scene, its latent variables z and what the cameras make of them (the
depth images, the TSDF V and what is read from V)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from simulators.grasping.perception.camera import CameraIntrinsics
from simulators.grasping.perception.tsdf import TSDFVolume, tsdf_from_depth
from simulators.grasping.world.scene import Latent

__all__ = ["Scene"]


@dataclass
class Scene:
    """One sampled scene: the latent variables z and what the cameras make of them.

    Attributes:
        seed: the seed it was drawn from.
        latent: the latent variables z (``scene.Latent``).
        tsdf: V, float32 (N, N, N), N = 40, indexed [x, y, z] over the workspace.
        bbox: (low (3,), high (3,)) float64, the object voxels' bounding box in S (metres).
        object_pose: f(V) = (x, y, z, yaw), float32 (4,), read from the TSDF.
        depths: (V, H, W) float32 noisy depth images in metres.
        extrinsics: (V, 4, 4) float64 world -> camera transforms (OpenCV convention).
        intrinsics: the camera intrinsics.
        volume: the 40^3 ``TSDFVolume`` (point cloud, object points).
        fine_resolution: N of ``tsdf_fine``.

    ``tsdf_fine`` (float32 (120, 120, 120), the same fusion on a finer grid, for collision
    checks and pictures) is fused from the depth images on first access and cached: it costs
    several times the 40^3 fusion and the network never needs it.
    """

    seed: int
    latent: Latent
    tsdf: np.ndarray
    bbox: tuple[np.ndarray, np.ndarray]
    object_pose: np.ndarray
    depths: np.ndarray
    extrinsics: np.ndarray
    intrinsics: CameraIntrinsics
    volume: TSDFVolume
    fine_resolution: int = 120
    _fine: TSDFVolume | None = field(default=None, repr=False)

    @property
    def fine_volume(self) -> TSDFVolume:
        """The fine ``TSDFVolume`` (fused on first access)."""
        if self._fine is None:
            v = self.volume
            self._fine = tsdf_from_depth(
                self.depths,
                self.intrinsics,
                self.extrinsics,
                size=v.size,
                resolution=self.fine_resolution,
                origin=tuple(v.origin),
            )
        return self._fine

    @property
    def tsdf_fine(self) -> np.ndarray:
        """float32 (120, 120, 120) TSDF grid of the scene (see the class docstring)."""
        return self.fine_volume.grid
