r"""The volumes V of a dataset: a cache beside the labels, rebuilt from the scene seeds.

A scene's labels (64 grasps, their outcomes, the object's pose and box from V) are about 2 KB
and take a minute of trials to make; its TSDF :math:`V` (40^3 float32, about 49 KB compressed) is
a pure function of the scene seed, remade in about 0.35 s. So a dataset folder keeps the label
shards (``shard-<k>.npz``, committed to the repository) and, under ``volumes/``, one volume file
per shard (``volumes/shard-<k>.npz``: ``seeds (S,)``, ``tsdf (S, N, N, N)``), a cache that is
never committed and can be deleted at any time.

Each label shard stores the digest of every scene's V (:func:`volume_digest`, SHA-256 of its
shape and float32 bytes). A volume read from the cache or rebuilt from its seed must match it;
a mismatch is an error that names the scene and what differs between the machine that
generated the dataset and this one (:func:`environment` is recorded in ``dataset.json``).
"""

from __future__ import annotations

import hashlib
import io
import platform
import sys
import zipfile
from importlib import metadata
from pathlib import Path

import numpy as np

__all__ = [
    "VOLUMES",
    "volume_digest",
    "volume_path",
    "encode_volumes",
    "encode_npz",
    "read_volumes",
    "environment",
    "environment_differences",
]

#: The cache folder of a dataset's volumes, inside the dataset folder.
VOLUMES = "volumes"

_ZIP_TIME = (1980, 1, 1, 0, 0, 0)
_PACKAGES = ("numpy", "torch", "pybullet", "open3d-cpu", "open3d", "scipy")


def volume_digest(grid: np.ndarray) -> str:
    """SHA-256 (hex) of a TSDF's shape and float32 C-order bytes."""
    grid = np.ascontiguousarray(grid, dtype=np.float32)
    h = hashlib.sha256(repr(grid.shape).encode())
    h.update(grid.tobytes())
    return h.hexdigest()


def volume_path(root: Path, shard: int) -> Path:
    """``root / volumes / shard-<shard:05d>.npz``."""
    return Path(root) / VOLUMES / f"shard-{shard:05d}.npz"


def encode_volumes(seeds: list[int], grids: list[np.ndarray], resolution: int) -> bytes:
    """The volume file of one shard as bytes: ``seeds (S,) int64`` and ``tsdf (S, N, N, N)
    float32``, a zip of ``.npy`` members with a fixed timestamp (the same bytes for the same
    volumes on every machine)."""
    n = resolution
    tsdf = np.stack(grids).astype(np.float32) if grids else np.zeros((0, n, n, n), np.float32)
    arrays = {"seeds": np.array(seeds, dtype=np.int64).reshape(len(seeds)), "tsdf": tsdf}
    return encode_npz(arrays, compresslevel=1)


def encode_npz(arrays: dict[str, np.ndarray], compresslevel: int) -> bytes:
    """``arrays`` as the bytes of an ``.npz`` that ``np.load`` reads: one ``.npy`` member per
    key, in the dict's order, with a fixed timestamp (1980-01-01) and deflate at
    ``compresslevel``, so the same arrays give the same bytes on every machine
    (``np.savez_compressed`` stamps the current time into every member)."""
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as archive:
        for key, value in arrays.items():
            member = io.BytesIO()
            np.lib.format.write_array(member, np.ascontiguousarray(value), allow_pickle=False)
            info = zipfile.ZipInfo(f"{key}.npy", date_time=_ZIP_TIME)
            info.external_attr = 0o644 << 16
            archive.writestr(
                info, member.getvalue(), zipfile.ZIP_DEFLATED, compresslevel=compresslevel
            )
    return out.getvalue()


def read_volumes(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``(seeds (S,), tsdf (S, N, N, N))`` of a volume file.

    Raises:
        ValueError: naming the file, if it is unreadable or inconsistent.
    """
    try:
        with np.load(path, allow_pickle=False) as data:
            seeds, tsdf = data["seeds"], data["tsdf"]
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as err:
        raise ValueError(
            f"volume file {str(path)!r} is corrupt ({type(err).__name__}: {err}); delete it "
            "and it is rebuilt from the scene seeds"
        ) from err
    if len(seeds) != len(tsdf):
        raise ValueError(f"volume file {str(path)!r} holds {len(seeds)} seeds and {len(tsdf)} V")
    return seeds, tsdf


def environment() -> dict:
    """What V depends on besides the seed: Python, the platform and the libraries' versions."""
    versions = {}
    for name in _PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return {
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "machine": platform.machine(),
        **versions,
    }


def environment_differences(recorded: dict | None) -> str:
    """What differs between ``recorded`` (a dataset's :func:`environment`) and this machine,
    in words."""
    if not recorded:
        return "the dataset recorded no environment to compare with"
    here = environment()
    diffs = [
        f"{k} {recorded.get(k, 'absent')} there, {here.get(k, 'absent')} here"
        for k in sorted(set(recorded) | set(here))
        if recorded.get(k) != here.get(k)
    ]
    if not diffs:
        return "the same Python, platform and libraries: V is not reproducible on this machine"
    return "; ".join(diffs)
