"""Perception for the grasping simulator: cameras, depth images, depth noise, TSDF.

The pipeline of the paper's observation model, one stage per module:

- ``camera``: pinhole intrinsics and the VGN/GIGA camera trajectory around the workspace
  (OpenCV world -> camera extrinsics).
- ``depth``: z-depth images by Open3D ray casting of the scene meshes (the default, faster
  than pybullet's TinyRenderer for the same images, see benchmarks/render_speed.py) or by
  pybullet, and the "dex" depth noise model.
- ``tsdf``: TSDF fusion into N^3 voxels over the workspace (Open3D), and the quantities read
  from it: the surface point cloud, the object's points, voxel bounding box and pose f(V).

This module re-exports the public names of the three.
"""

from simulators.grasping.perception.camera import CameraIntrinsics, camera_extrinsics, look_at
from simulators.grasping.perception.depth import (
    DEFAULT_RENDERER,
    FAR,
    NEAR,
    RaycastRenderer,
    add_dex_noise,
    box_mesh,
    render_depth_pybullet,
    render_depth_raycast,
    render_depths,
    transform_mesh,
)
from simulators.grasping.perception.tsdf import (
    MIN_OBJECT_HEIGHT,
    TSDFVolume,
    check_depths,
    tsdf_from_depth,
)

__all__ = [
    "CameraIntrinsics",
    "camera_extrinsics",
    "look_at",
    "DEFAULT_RENDERER",
    "NEAR",
    "FAR",
    "RaycastRenderer",
    "render_depth_pybullet",
    "render_depth_raycast",
    "render_depths",
    "add_dex_noise",
    "box_mesh",
    "transform_mesh",
    "TSDFVolume",
    "tsdf_from_depth",
    "check_depths",
    "MIN_OBJECT_HEIGHT",
]
