r"""Training data of the grasp classifier, generated and stored by scene.

For scene :math:`j` (seed ``scene_seed(j)``) the simulator draws the latent :math:`z`, renders the
depth images and fuses :math:`V`; then :math:`M` grasps :math:`h_{jk} \sim p(h \mid V_j)` are
drawn and simulated, :math:`S_{jk} \sim p(S \mid h_{jk}, z_j)`. A scene's :math:`M` tuples
:math:`(S_{jk}, h_{jk}, V_j)` are draws of the joint :math:`p(S, h \mid V_j)`, the positives of
the ratio classifier; its negatives :math:`h' \sim p(h \mid V_j)` are drawn during training.

Storage: a folder with ``dataset.json`` (the :class:`DatasetConfig`, the format, the machine it
was started on, and once complete, a summary with the outcome-reason mix) and label shards
``shard-00000.npz``, ... of ``scenes_per_shard`` scenes each: everything but the volumes V,
whose digests they hold. The volumes live in a cache beside them, ``volumes/shard-<k>.npz``,
rebuilt from the scene seeds when missing (:mod:`simulators.grasping.data.volumes`): the label
shards are small enough (about 2 KB a scene) to be committed to a repository, and a dataset
grows from day to day, shard by shard, on any machine. A shard is a pure function of the config
and its index (every scene and its grasps are seeded by the scene seed), so shards can be
written in any order, by any process, an interrupted run resumes by skipping the shards already
on disk, and the result equals one uninterrupted run.

**Bytes.** :func:`encode_shard` writes the zip archive of ``.npy`` members itself (what
``np.load`` reads), with a fixed member order, a fixed timestamp (1980-01-01) and deflate level 6:
``np.savez_compressed`` would stamp the current time into every member, so two runs of the same
config would give different files. The same config thus gives the same shard files byte for byte
on every executor (with the same zlib). Every file is written to a per-process temporary name
(``<name>.<pid>.tmp``) and moved into place with ``os.replace``, so a reader never sees a partial
shard.

**Why npz shards and not HDF5 / zarr.** 8,000 scenes of V (40^3 float32, 256 KB each) are 2 GB in
memory: they fit (a quarter of a laptop's 8 GB, 2% of a training machine's 128 GB), so training
keeps them in one contiguous array (:class:`~simulators.grasping.data.dataset.GraspDataset`) and
never needs random access into storage. A shard of 10 scenes already is a chunk, compressed by
scene, and :func:`iter_shards` streams them one at a time for work that does not need them all.

Label shard arrays (``S`` scenes, ``M`` grasps):
``seeds (S,) int64``, ``pose (S, 4) float32``, ``bbox (S, 2, 3) float64``,
``grasps (S, M, 7) float32``, ``success (S, M) bool``, ``reason (S, M) int8`` (index into
``trial.REASONS``), ``objects (S,) str``, ``digests (S,) str`` (of each scene's V),
``skipped (K,) int64`` (seeds whose TSDF showed no object), ``trial (1,) str``, the trial
version that labelled them, and ``code (1,) str``, the version of the code that ran it
(:func:`~simulators.grasping.data.provenance.code_version`; shards written before it was
stamped have none).
"""

from __future__ import annotations

import json
import math
import os
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from simulators.grasping.data.provenance import UNRECORDED
from simulators.grasping.data.volumes import encode_npz, environment, volume_digest
from simulators.grasping.hand.hands import DEFAULT_HAND
from simulators.grasping.hand.version import UNVERSIONED, hand_of_version, trial_version

__all__ = [
    "DatasetConfig",
    "scene_seed",
    "shard_path",
    "encode_shard",
    "write_shard",
    "write_bytes_atomic",
    "write_json_atomic",
    "read_shard",
    "read_shard_with_stamps",
    "read_shard_stamps",
    "ShardStamps",
    "read_json",
    "iter_shards",
    "read_config",
    "SHARD_KEYS",
    "FORMAT",
    "dataset_header",
]

SHARD_KEYS = (
    "seeds",
    "pose",
    "bbox",
    "grasps",
    "success",
    "reason",
    "objects",
    "digests",
    "skipped",
)
#: The layout of a dataset folder: 2, label shards with the volumes in a cache beside them.
FORMAT = 2
_DEFLATE_LEVEL = 6


@dataclass(frozen=True)
class DatasetConfig:
    """What to generate.

    Args:
        object_set: the simulator's object set ("train" for training data, or a folder).
        num_scenes: number of scene seeds tried (scenes without a visible object are skipped).
        grasps_per_scene: M, prior grasps simulated per scene.
        scenes_per_shard: scenes stored per file.
        seed: base seed; scene j uses ``scene_seed(seed, j)``.
        object_scale: length factor of a folder's meshes (``objects.object_set``'s ``scale``).
        fit_objects: fit a folder's objects to the hand instead of refusing the wrong sizes.
        trial_version: the version of the trial that labels the grasps
            (:func:`~simulators.grasping.hand.version.trial_version`; default: the
            simulator's default trial). A dataset is generated, extended and read with one
            trial only.

    Raises:
        ValueError: a count below 1, a negative seed, a bad scale, or values of the wrong type.
    """

    object_set: str = "train"
    num_scenes: int = 80
    grasps_per_scene: int = 64
    scenes_per_shard: int = 10
    seed: int = 0
    object_scale: float = 1.0
    fit_objects: bool = False
    trial_version: str = field(default_factory=trial_version)

    def __post_init__(self) -> None:
        if not isinstance(self.object_set, str) or not self.object_set:
            raise ValueError(f"object_set must be a non-empty name, got {self.object_set!r}")
        for name in ("num_scenes", "grasps_per_scene", "scenes_per_shard", "seed"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer):
                raise ValueError(f"{name} must be an int, got {value!r}")
            if value < (0 if name == "seed" else 1):
                raise ValueError(f"{name} must be >= {0 if name == 'seed' else 1}, got {value}")
        if not (isinstance(self.object_scale, int | float) and math.isfinite(self.object_scale)):
            raise ValueError(f"object_scale must be a finite number, got {self.object_scale!r}")
        if self.object_scale <= 0:
            raise ValueError(f"object_scale must be > 0, got {self.object_scale}")
        if not isinstance(self.fit_objects, bool):
            raise ValueError(f"fit_objects must be a bool, got {self.fit_objects!r}")
        if not isinstance(self.trial_version, str) or not self.trial_version:
            raise ValueError(
                f"trial_version must be a non-empty string, got {self.trial_version!r}"
            )

    @property
    def hand(self) -> str:
        """The name of the hand whose trials label the dataset (its trial version's prefix;
        the default hand for unversioned data)."""
        return hand_of_version(self.trial_version) or DEFAULT_HAND

    @property
    def num_shards(self) -> int:
        """Number of shard files."""
        return -(-self.num_scenes // self.scenes_per_shard)

    def shard_scenes(self, shard: int) -> range:
        """Scene indices j of shard ``shard``."""
        start = shard * self.scenes_per_shard
        return range(start, min(start + self.scenes_per_shard, self.num_scenes))


def scene_seed(seed: int, index: int) -> int:
    """Seed of scene ``index`` of a dataset with base seed ``seed`` (disjoint blocks of 10^6)."""
    return int(seed) * 1_000_000 + int(index)


def shard_path(root: Path, shard: int) -> Path:
    """``root / shard-<shard:05d>.npz``."""
    return Path(root) / f"shard-{shard:05d}.npz"


def _temporary(path: Path) -> Path:
    return path.with_name(f"{path.name}.{os.getpid()}.tmp")


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to a per-process temporary file, sync it, and move it onto ``path``."""
    tmp = _temporary(Path(path))
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def read_json(path: str | os.PathLike) -> dict:
    """The JSON object in the file ``path``.

    Raises:
        FileNotFoundError: there is no such file.
        ValueError: the file is not JSON, or holds something other than an object; the message
            names the file and where it breaks.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{str(path)!r} does not exist")
    try:
        value = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{str(path)!r} is not valid JSON ({err})") from None
    if not isinstance(value, dict):
        raise ValueError(f"{str(path)!r} holds a JSON {type(value).__name__}, not an object")
    return value


def write_json_atomic(path: Path, payload: dict) -> None:
    """Write ``payload`` as indented JSON, atomically (:func:`write_bytes_atomic`)."""
    write_bytes_atomic(Path(path), json.dumps(payload, indent=2).encode())


def encode_shard(
    scenes: list[dict],
    skipped: list[int],
    num_grasps: int,
    trial: str = UNVERSIONED,
    code: str | None = None,
) -> bytes:
    """The label shard of ``scenes`` as bytes: a deterministic ``.npz`` (module docstring).

    Args:
        scenes: dicts with ``seed``, ``tsdf (N, N, N)`` (stored as its digest), ``pose (4,)``,
            ``bbox (2, 3)``, ``grasps (M, 7)``, ``success (M,)``, ``reason (M,)`` and
            ``object`` (its name).
        skipped: seeds whose TSDF showed no object.
        num_grasps: M, for the shape of an empty shard.
        trial: the version of the trial that labelled the grasps, stored as the member
            ``trial.npy`` (one string; none for
            :data:`~simulators.grasping.hand.version.UNVERSIONED`, the layout of shards
            written before versions).
        code: the version of the code that labelled them, stored as the member ``code.npy``
            (None: no member, the layout of shards written before code versions).
    """

    def stack(key: str, shape: tuple, dtype) -> np.ndarray:
        if not scenes:
            return np.zeros((0, *shape), dtype=dtype)
        return np.stack([s[key] for s in scenes]).astype(dtype)

    m = num_grasps
    arrays = {
        "seeds": np.array([s["seed"] for s in scenes], dtype=np.int64),
        "digests": np.array([volume_digest(s["tsdf"]) for s in scenes], dtype="<U64").reshape(
            len(scenes)
        ),
        "pose": stack("pose", (4,), np.float32),
        "bbox": stack("bbox", (2, 3), np.float64),
        "grasps": stack("grasps", (m, 7), np.float32),
        "success": stack("success", (m,), bool),
        "reason": stack("reason", (m,), np.int8),
        "objects": np.array([s["object"] for s in scenes], dtype=str).reshape(len(scenes)),
        "skipped": np.array(skipped, dtype=np.int64).reshape(len(skipped)),
    }
    keys = SHARD_KEYS
    if trial != UNVERSIONED:
        arrays["trial"], keys = np.array([trial], dtype=str), (*SHARD_KEYS, "trial")
    if code is not None:
        arrays["code"], keys = np.array([code], dtype=str), (*keys, "code")
    return encode_npz({key: arrays[key] for key in keys}, compresslevel=_DEFLATE_LEVEL)


def write_shard(
    path: Path,
    scenes: list[dict],
    skipped: list[int],
    num_grasps: int,
    trial: str = UNVERSIONED,
    code: str | None = None,
) -> None:
    """:func:`encode_shard`, written atomically to ``path``."""
    write_bytes_atomic(path, encode_shard(scenes, skipped, num_grasps, trial, code))


@dataclass(frozen=True)
class ShardStamps:
    """What labelled a shard: its trial version (or :data:`UNVERSIONED`, written before versions
    were stored) and the version of the code that ran it (or :data:`UNRECORDED`)."""

    trial: str
    code: str


def _stamps(data) -> ShardStamps:
    """The stamps of an open shard archive ``data`` (an ``np.load`` result)."""

    def stamp(key: str, missing: str) -> str:
        return str(data[key][0]) if key in data.files else missing

    return ShardStamps(stamp("trial", UNVERSIONED), stamp("code", UNRECORDED))


def read_shard_stamps(path: Path) -> ShardStamps:
    """The :class:`ShardStamps` of a shard, read without its arrays.

    Raises:
        ValueError: naming the file, if it cannot be read.
    """
    try:
        with np.load(path, allow_pickle=False) as data:
            return _stamps(data)
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as err:
        raise ValueError(f"shard {str(path)!r} is corrupt ({type(err).__name__}: {err})") from err


def read_shard(path: Path, keys: tuple[str, ...] = SHARD_KEYS) -> dict[str, np.ndarray]:
    """Load one shard's arrays ``keys`` (all by default; ``("seeds", "reason")`` reads no V).

    Raises:
        ValueError: naming the file, if it is unreadable, incomplete or inconsistent.
    """
    return read_shard_with_stamps(path, keys)[0]


def read_shard_with_stamps(
    path: Path, keys: tuple[str, ...] = SHARD_KEYS
) -> tuple[dict[str, np.ndarray], ShardStamps]:
    """:func:`read_shard` and :func:`read_shard_stamps` of one opening of the file.

    Raises:
        ValueError: naming the file, if it is unreadable, incomplete or inconsistent.
    """
    unknown = set(keys) - set(SHARD_KEYS)
    if unknown or "seeds" not in keys:
        raise ValueError(f"keys must include 'seeds' and come from {SHARD_KEYS}, got {keys}")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {key: data[key] for key in keys}
            stamps = _stamps(data)
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as err:
        raise ValueError(
            f"shard {str(path)!r} is corrupt or incomplete ({type(err).__name__}: "
            f"{err}); delete it and run the generation again to rewrite it"
        ) from err
    s = len(arrays["seeds"])
    for key in set(keys) - {"seeds", "skipped"}:
        if len(arrays[key]) != s:
            raise ValueError(
                f"shard {str(path)!r} is inconsistent: {key} has {len(arrays[key])} "
                f"scenes, seeds has {s}"
            )
    return arrays, stamps


def iter_shards(root: Path, missing_ok: bool = False) -> Iterator[dict[str, np.ndarray]]:
    """The shards of a dataset folder one at a time, in order (a shard of S scenes holds
    S x 256 KB of V at N = 40), for passes over data that need not be in memory at once.

    Raises:
        ValueError: a shard is missing (unless ``missing_ok``) or corrupt.
    """
    root = Path(root)
    config = read_config(root)
    for k in range(config.num_shards):
        path = shard_path(root, k)
        if not path.is_file():
            if missing_ok:
                continue
            raise ValueError(
                f"dataset {str(root)!r} is incomplete: {path.name} is missing; run the "
                "generation again to finish it"
            )
        yield read_shard(path)


def dataset_header(config: DatasetConfig) -> dict:
    """What ``dataset.json`` holds from the start: the config, the format and the environment
    of the machine that starts it (its libraries decide V's bytes)."""
    from dataclasses import asdict

    return {"config": asdict(config), "format": FORMAT, "environment": environment()}


def read_config(root: Path) -> DatasetConfig:
    """The :class:`DatasetConfig` in ``root / dataset.json``.

    Raises:
        FileNotFoundError: no ``dataset.json``. ValueError: a corrupt one, or a dataset of
            another format (volumes inside the shards: generate it again).
    """
    meta_file = Path(root) / "dataset.json"
    if not meta_file.is_file():
        raise FileNotFoundError(f"{str(root)!r} is not a grasp dataset: no dataset.json")
    meta = read_json(meta_file)
    if meta.get("format", 1) != FORMAT:
        raise ValueError(
            f"{str(meta_file)!r} is a dataset of format {meta.get('format', 1)} (volumes inside "
            f"the shards); this version reads format {FORMAT} (label shards and a volume "
            "cache): generate it again"
        )
    try:
        stored = meta["config"]
        # a dataset written before trial versions were recorded was labelled by an older trial
        return DatasetConfig(**{"trial_version": UNVERSIONED, **stored})
    except (ValueError, KeyError, TypeError) as err:
        raise ValueError(f"{str(meta_file)!r} is corrupt: {err}") from err
