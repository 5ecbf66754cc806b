"""Depth images from a real (or any) camera on disk, for ``sbi-grasp grasp --depth DIR``.

The folder holds the images and one ``cameras.json``::

    {
      "intrinsics": {"width": 640, "height": 480, "fx": 540.0, "fy": 540.0,
                     "cx": 320.0, "cy": 240.0},
      "workspace": {"size": 0.30, "origin": [-0.15, -0.15, 0.0]},
      "views": [
        {"depth": "depth_000.npy", "extrinsic": [[...4 numbers...], ... 4 rows]},
        ...
      ]
    }

- ``intrinsics``: the pinhole camera of every view (pixels).
- ``extrinsic``: the world -> camera transform (4 x 4, OpenCV convention: x right, y down, z
  along the optical axis) of the view; the world frame has the table top at z = 0 and the
  workspace cube ``[origin, origin + size]`` (default: the 0.30 m cube centred on x = y = 0).
- ``depth``: a file name in the folder: ``.npy`` (H, W) or a 16-bit ``.png``; 0 means no
  measurement. The unit is metres, or millimetres with ``depth_unit="mm"`` (``--depth-unit
  mm``; 16-bit PNGs from depth cameras usually hold millimetres).

:func:`write_depth_folder` writes this format (the test writes the simulator's own views);
:func:`read_depth_folder` reads and validates it; :func:`tsdf_from_folder` fuses the views into
the TSDF the network takes.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict
from pathlib import Path

import numpy as np

from simulators.grasping.perception.camera import CameraIntrinsics, check_extrinsic
from simulators.grasping.perception.tsdf import (
    WORKSPACE_ORIGIN,
    WORKSPACE_SIZE,
    TSDFVolume,
    check_depths,
    tsdf_from_depth,
)

__all__ = ["write_depth_folder", "read_depth_folder", "tsdf_from_folder"]

CAMERAS = "cameras.json"


def write_depth_folder(
    folder: str | os.PathLike,
    depths: np.ndarray,
    intrinsics: CameraIntrinsics,
    extrinsics: np.ndarray,
    depth_unit: str = "m",
    size: float = WORKSPACE_SIZE,
    origin: tuple[float, float, float] = WORKSPACE_ORIGIN,
) -> Path:
    """Write depth images (V, H, W) in metres with their cameras: ``.npy`` files in metres, or
    16-bit PNGs in millimetres with ``depth_unit="mm"``. Returns the folder."""
    if depth_unit not in ("m", "mm"):
        raise ValueError(f"depth_unit must be 'm' or 'mm', got {depth_unit!r}")
    check_depths(depths, "m")  # in metres, finite and >= 0 (a 16-bit PNG would clip them)
    if depth_unit == "mm" and np.max(depths) * 1000.0 > 65535:
        raise ValueError(
            f"depths up to {np.max(depths):.4g} m do not fit a 16-bit PNG in millimetres "
            "(at most 65.535 m)"
        )
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    views = []
    for i, (depth, ext) in enumerate(zip(depths, extrinsics, strict=True)):
        if depth_unit == "mm":
            from PIL import Image

            name = f"depth_{i:03d}.png"
            mm = np.clip(np.round(np.asarray(depth) * 1000.0), 0, 65535).astype(np.uint16)
            Image.fromarray(mm).save(folder / name)
        else:
            name = f"depth_{i:03d}.npy"
            np.save(folder / name, np.asarray(depth, dtype=np.float32))
        views.append({"depth": name, "extrinsic": np.asarray(ext, dtype=float).tolist()})
    meta = {
        "intrinsics": asdict(intrinsics),
        "workspace": {"size": float(size), "origin": [float(v) for v in origin]},
        "views": views,
    }
    (folder / CAMERAS).write_text(json.dumps(meta, indent=2))
    return folder


def _read_image(path: Path) -> np.ndarray:
    if not path.is_file():
        raise FileNotFoundError(f"depth image {str(path)!r} named in {CAMERAS} does not exist")
    if path.suffix == ".npy":
        return np.load(path, allow_pickle=False)
    if path.suffix == ".png":
        from PIL import Image

        return np.asarray(Image.open(path))
    raise ValueError(f"depth image {path.name!r}: use .npy or a 16-bit .png")


def read_depth_folder(folder: str | os.PathLike, depth_unit: str = "m") -> dict:
    """Read a folder in the format of the module docstring.

    Returns:
        ``{"depths": (V, H, W) float32 as stored, "intrinsics": CameraIntrinsics,
        "extrinsics": (V, 4, 4), "size": float, "origin": (3,), "depth_unit": str}``.

    Raises:
        FileNotFoundError: no ``cameras.json``, or a missing image.
        ValueError: a malformed entry (named in the message).
    """
    folder = Path(folder)
    meta_file = folder / CAMERAS
    if not meta_file.is_file():
        raise FileNotFoundError(
            f"{str(folder)!r} has no {CAMERAS} (intrinsics, camera poses and image names; see "
            "simulators/grasping/perception/folder.py for the format)"
        )
    try:
        meta = json.loads(meta_file.read_text())
        intrinsics = CameraIntrinsics(**meta["intrinsics"])
        views = meta["views"]
        workspace = meta.get("workspace", {})
    except (ValueError, KeyError, TypeError) as err:
        raise ValueError(f"{str(meta_file)!r} is malformed: {err}") from err
    if not views:
        raise ValueError(f"{str(meta_file)!r} lists no views")
    depths, extrinsics = [], []
    for i, view in enumerate(views):
        if "depth" not in view or "extrinsic" not in view:
            raise ValueError(f"views[{i}] of {str(meta_file)!r} needs 'depth' and 'extrinsic'")
        image = _read_image(folder / view["depth"]).astype(np.float32)
        if image.shape != (intrinsics.height, intrinsics.width):
            raise ValueError(
                f"views[{i}]: image {view['depth']!r} is {image.shape[1]} x {image.shape[0]}, "
                f"the intrinsics say {intrinsics.width} x {intrinsics.height}"
            )
        ext = check_extrinsic(view["extrinsic"], f"views[{i}]: extrinsic")
        depths.append(image)
        extrinsics.append(ext)
    try:
        size = float(workspace.get("size", WORKSPACE_SIZE))
        origin = np.asarray(workspace.get("origin", WORKSPACE_ORIGIN), dtype=np.float64)
    except (ValueError, TypeError) as err:
        raise ValueError(f"{str(meta_file)!r}: the workspace is malformed: {err}") from err
    if not (np.isfinite(size) and size > 0):
        raise ValueError(f"{str(meta_file)!r}: the workspace size must be > 0 m, got {size}")
    if origin.shape != (3,) or not np.isfinite(origin).all():
        raise ValueError(
            f"{str(meta_file)!r}: the workspace origin must be 3 finite numbers, got "
            f"{origin.tolist()}"
        )
    return {
        "depths": np.stack(depths),
        "intrinsics": intrinsics,
        "extrinsics": np.stack(extrinsics),
        "size": size,
        "origin": origin,
        "depth_unit": depth_unit,
    }


def tsdf_from_folder(
    folder: str | os.PathLike, depth_unit: str = "m", resolution: int = 40
) -> TSDFVolume:
    """Fuse the folder's views into a TSDF of ``resolution``^3 over its workspace cube."""
    data = read_depth_folder(folder, depth_unit)
    return tsdf_from_depth(
        data["depths"],
        data["intrinsics"],
        data["extrinsics"],
        size=data["size"],
        resolution=resolution,
        origin=tuple(data["origin"]),
        depth_unit=depth_unit,
    )
