r"""Training data of the grasp classifier, generated and stored by scene.

For scene :math:`j` (seed ``scene_seed(j)``) the simulator draws the latent :math:`z`, renders the
depth images and fuses :math:`V`; then :math:`M` grasps :math:`h_{jk} \sim p(h \mid V_j)` are
drawn and simulated, :math:`S_{jk} \sim p(S \mid h_{jk}, z_j)`. A scene's :math:`M` tuples
:math:`(S_{jk}, h_{jk}, V_j)` are draws of the joint :math:`p(S, h \mid V_j)`, the positives of
the ratio classifier; its negatives :math:`h' \sim p(h \mid V_j)` are drawn during training.

Storage: a folder with ``dataset.json`` (the :class:`DatasetConfig`, and once complete, a summary
with the outcome-reason mix) and shards ``shard-00000.npz``, ... of ``scenes_per_shard`` scenes
each. A shard is a pure function of the config and its index (every scene and its grasps are
seeded by the scene seed), so shards can be written in any order, an interrupted run resumes by
skipping the shards already on disk, and the result equals one uninterrupted run. Every file is
written to a temporary name and moved into place with ``os.replace``, so a shard on disk is
always complete.

Shard arrays (``S`` scenes, ``M`` grasps, ``N`` = 40):
``seeds (S,) int64``, ``tsdf (S, N, N, N) float32``, ``pose (S, 4) float32``,
``bbox (S, 2, 3) float64``, ``grasps (S, M, 7) float32``, ``success (S, M) bool``,
``reason (S, M) int8`` (index into ``trial.REASONS``), ``objects (S,) str``,
``skipped (K,) int64`` (seeds whose TSDF showed no object).

Augmentation (:func:`rotate_scenes`): a rotation :math:`R_k` by :math:`k \pi / 2` about the
vertical axis through the workspace centre maps the voxel grid onto itself, and the scene
distribution (table yaw, object yaw and position, and closely the ring of cameras) is
invariant under it, so :math:`(S, R_k h, R_k V)` is a draw of the same joint as
:math:`(S, h, V)`. ``GraspDataset.simulations(rotations=4)`` adds the three rotated copies of
every scene: four times the data, and a classifier that cannot learn a preferred direction in
the workspace from a few scenes.
"""

from __future__ import annotations

import json
import os
import zipfile
from collections import Counter
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from simulators.grasping.network import pack_context
from simulators.grasping.trial import REASONS

__all__ = ["DatasetConfig", "scene_seed", "generate_dataset", "summarize", "rotate_scenes",
           "GraspDataset", "SceneBatch"]

_KEYS = ("seeds", "tsdf", "pose", "bbox", "grasps", "success", "reason", "objects", "skipped")


@dataclass(frozen=True)
class DatasetConfig:
    """What to generate.

    Args:
        object_set: the simulator's object set ("train" for training data).
        num_scenes: number of scene seeds tried (scenes without a visible object are skipped).
        grasps_per_scene: M, prior grasps simulated per scene.
        scenes_per_shard: scenes stored per file.
        seed: base seed; scene j uses ``scene_seed(seed, j)``.
    """

    object_set: str = "train"
    num_scenes: int = 80
    grasps_per_scene: int = 64
    scenes_per_shard: int = 10
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("num_scenes", "grasps_per_scene", "scenes_per_shard"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")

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


def _shard_path(root: Path, shard: int) -> Path:
    return root / f"shard-{shard:05d}.npz"


def _atomic_write_json(path: Path, payload: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(payload, indent=2))
    os.replace(tmp, path)


def _simulate_scene(sim, seed: int, num_grasps: int) -> dict:
    """One scene and its M simulated prior grasps (grasps seeded by the scene seed)."""
    scene = sim.sample_scene(seed)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        hs = sim.prior(scene).sample((num_grasps,)).double().numpy()
    outcomes = sim.simulate_many(hs, scene)
    return {
        "seed": seed,
        "tsdf": np.asarray(scene.tsdf, dtype=np.float32),
        "pose": np.asarray(scene.object_pose, dtype=np.float32),
        "bbox": np.stack([scene.bbox[0], scene.bbox[1]]).astype(np.float64),
        "grasps": hs.astype(np.float32),
        "success": np.array([o.success for o in outcomes], dtype=bool),
        "reason": np.array([REASONS.index(o.reason) for o in outcomes], dtype=np.int8),
        "object": scene.latent.object_name,
    }


def _write_shard(path: Path, scenes: list[dict], skipped: list[int], resolution: int,
                 num_grasps: int) -> None:
    def stack(key: str, shape: tuple, dtype) -> np.ndarray:
        if not scenes:
            return np.zeros((0, *shape), dtype=dtype)
        return np.stack([s[key] for s in scenes]).astype(dtype)

    n, m = resolution, num_grasps
    arrays = {
        "seeds": np.array([s["seed"] for s in scenes], dtype=np.int64),
        "tsdf": stack("tsdf", (n, n, n), np.float32),
        "pose": stack("pose", (4,), np.float32),
        "bbox": stack("bbox", (2, 3), np.float64),
        "grasps": stack("grasps", (m, 7), np.float32),
        "success": stack("success", (m,), bool),
        "reason": stack("reason", (m,), np.int8),
        "objects": np.array([s["object"] for s in scenes], dtype=str),
        "skipped": np.array(skipped, dtype=np.int64),
    }
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez_compressed(f, **arrays)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _read_shard(path: Path) -> dict[str, np.ndarray]:
    """Load one shard; ValueError naming the file if it is unreadable or incomplete."""
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {key: data[key] for key in _KEYS}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as err:
        raise ValueError(f"shard {str(path)!r} is corrupt or incomplete ({type(err).__name__}: "
                         f"{err}); delete it and run the generation again to rewrite it") from err
    s = len(arrays["seeds"])
    for key in ("tsdf", "pose", "bbox", "grasps", "success", "reason", "objects"):
        if len(arrays[key]) != s:
            raise ValueError(f"shard {str(path)!r} is inconsistent: {key} has {len(arrays[key])} "
                             f"scenes, seeds has {s}")
    return arrays


def _read_config(root: Path) -> DatasetConfig:
    meta_file = root / "dataset.json"
    if not meta_file.is_file():
        raise FileNotFoundError(f"{str(root)!r} is not a grasp dataset: no dataset.json")
    try:
        return DatasetConfig(**json.loads(meta_file.read_text())["config"])
    except (ValueError, KeyError, TypeError) as err:
        raise ValueError(f"{str(meta_file)!r} is corrupt: {err}") from err


def generate_dataset(root: str | os.PathLike, config: DatasetConfig | None = None,
                     max_shards: int | None = None, show_progress: bool = True,
                     simulator=None) -> dict:
    """Generate (or resume) a dataset in the folder ``root``.

    Args:
        root: the dataset folder (created).
        config: what to generate; a folder holding another config is refused.
        max_shards: write at most this many new shards, then return (to budget a run or to
            test resuming); ``None`` writes all missing ones.
        show_progress: a tqdm bar over scenes.
        simulator: a ``GraspSimulator`` to use (default: a new one on ``config.object_set``).

    Returns:
        The summary (also written to ``dataset.json`` once every shard exists): scenes, grasps,
        skipped seeds, success rate, outcome-reason counts, ``complete``.

    Raises:
        ValueError: ``root`` holds a dataset with a different config, or a corrupt shard.
    """
    from tqdm.auto import tqdm

    from simulators.grasping.simulator import GraspSimulator

    config = config or DatasetConfig()
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    if (root / "dataset.json").is_file():
        existing = _read_config(root)
        if existing != config:
            raise ValueError(f"{str(root)!r} holds a dataset with a different config "
                             f"({existing}; asked for {config}): use another folder or the same "
                             "options")
    else:
        _atomic_write_json(root / "dataset.json", {"config": asdict(config), "complete": False})
    missing = [k for k in range(config.num_shards) if not _shard_path(root, k).is_file()]
    todo = missing if max_shards is None else missing[: max(0, int(max_shards))]
    own = simulator is None
    sim = GraspSimulator(config.object_set) if own else simulator
    try:
        bar = tqdm(total=sum(len(config.shard_scenes(k)) for k in todo), unit="scene",
                   desc=f"generating {root.name}", disable=not show_progress)
        for shard in todo:
            scenes, skipped = [], []
            for j in config.shard_scenes(shard):
                seed = scene_seed(config.seed, j)
                try:
                    scenes.append(_simulate_scene(sim, seed, config.grasps_per_scene))
                except ValueError:  # the TSDF shows no object: the scene has no prior
                    skipped.append(seed)
                bar.update(1)
            _write_shard(_shard_path(root, shard), scenes, skipped,
                         sim.config.resolution, config.grasps_per_scene)
        bar.close()
    finally:
        if own:
            sim.close()
    return summarize(root)


def summarize(root: str | os.PathLike) -> dict:
    """Summary of the shards on disk (and ``dataset.json`` updated when all exist)."""
    root = Path(root)
    config = _read_config(root)
    present = [k for k in range(config.num_shards) if _shard_path(root, k).is_file()]
    counts: Counter = Counter()
    scenes = grasps = 0
    skipped: list[int] = []
    for k in present:
        shard = _read_shard(_shard_path(root, k))
        scenes += len(shard["seeds"])
        grasps += shard["reason"].size
        counts.update(REASONS[int(r)] for r in shard["reason"].ravel())
        skipped += [int(s) for s in shard["skipped"]]
    summary = {
        "config": asdict(config),
        "complete": len(present) == config.num_shards,
        "shards": len(present),
        "scenes": scenes,
        "grasps": grasps,
        "skipped_seeds": skipped,
        "success_rate": counts["success"] / grasps if grasps else 0.0,
        "reasons": {r: counts[r] for r in REASONS},
    }
    if summary["complete"]:
        _atomic_write_json(root / "dataset.json", summary)
    return summary


def _quarter_turn_quaternion(k: int) -> np.ndarray:
    angle = k * np.pi / 2
    return np.array([np.cos(angle / 2), 0.0, 0.0, np.sin(angle / 2)])


def _quaternion_product(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a b of (w, x, y, z) quaternions, b of shape (..., 4)."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
                     w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                     w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], axis=-1)


def rotate_scenes(k: int, tsdf: np.ndarray, pose: np.ndarray, bbox: np.ndarray,
                  grasps: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Scenes and grasps turned by ``k`` quarter turns about the workspace's vertical axis.

    The workspace is centred on x = y = 0, so the turn (x, y) -> (-y, x) maps voxel centres onto
    voxel centres: ``grid'[i, j] = grid[j, N - 1 - i]`` (``np.rot90`` on the x, y axes).

    Args:
        k: number of quarter turns (counter-clockwise seen from above).
        tsdf: (S, N, N, N); pose: (S, 4) (x, y, z, yaw, yaw of an axis in [-pi/2, pi/2));
        bbox: (S, 2, 3); grasps: (S, M, 7).

    Returns:
        The turned ``(tsdf, pose, bbox, grasps)``, same shapes and dtypes.
    """
    k = int(k) % 4
    if k == 0:
        return tsdf, pose, bbox, grasps
    c, s = np.cos(k * np.pi / 2).round(), np.sin(k * np.pi / 2).round()
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    grid = np.ascontiguousarray(np.rot90(tsdf, k, axes=(1, 2)))
    new_pose = pose.astype(np.float64).copy()
    new_pose[:, :3] = pose[:, :3] @ rot.T
    new_pose[:, 3] = (pose[:, 3] + k * np.pi / 2 + np.pi / 2) % np.pi - np.pi / 2
    corners = bbox.astype(np.float64) @ rot.T
    new_bbox = np.stack([corners.min(axis=1), corners.max(axis=1)], axis=1)
    new_grasps = grasps.astype(np.float64).copy()
    new_grasps[..., :3] = grasps[..., :3] @ rot.T
    new_grasps[..., 3:] = _quaternion_product(_quarter_turn_quaternion(k), grasps[..., 3:])
    return (grid.astype(tsdf.dtype), new_pose.astype(pose.dtype), new_bbox.astype(bbox.dtype),
            new_grasps.astype(grasps.dtype))


@dataclass
class SceneBatch:
    """Grasps of several scenes: ``contexts (U, C)`` packed scenes, ``theta (B, 7)`` grasps,
    ``x (B, 1)`` outcomes S (float 0/1) and ``context_index (B,)`` into ``contexts``."""

    contexts: Tensor
    theta: Tensor
    x: Tensor
    context_index: Tensor


class GraspDataset(torch.utils.data.Dataset):
    """A generated dataset in memory, one item per scene.

    Args:
        root: the folder written by :func:`generate_dataset`.
        allow_incomplete: accept a folder whose generation has not finished.

    Attributes:
        config: its :class:`DatasetConfig`.
        seeds: (S,) scene seeds; the other arrays are the shards' concatenated in scene order:
            ``tsdf (S, N, N, N)``, ``pose (S, 4)``, ``bbox (S, 2, 3)``, ``grasps (S, M, 7)``,
            ``success (S, M)``, ``reason (S, M)``, ``objects (S,)``.

    ``dataset[j]`` is a :class:`SceneBatch` of scene j alone; :meth:`batches` groups scenes.

    Raises:
        FileNotFoundError: no dataset in ``root``; ValueError: a corrupt or missing shard.
    """

    def __init__(self, root: str | os.PathLike, allow_incomplete: bool = False) -> None:
        self.root = Path(root)
        self.config = _read_config(self.root)
        shards = []
        for k in range(self.config.num_shards):
            path = _shard_path(self.root, k)
            if not path.is_file():
                if allow_incomplete:
                    continue
                raise ValueError(f"dataset {str(self.root)!r} is incomplete: {path.name} is "
                                 "missing; run the generation again to finish it")
            shards.append(_read_shard(path))
        if not shards or sum(len(s["seeds"]) for s in shards) == 0:
            raise ValueError(f"dataset {str(self.root)!r} holds no scenes")
        for key in _KEYS:
            setattr(self, key, np.concatenate([s[key] for s in shards]))

    def __len__(self) -> int:
        return len(self.seeds)

    def contexts(self) -> Tensor:
        """Packed scene contexts (S, N^3 + 10) (``network.pack_context``)."""
        return pack_context(self.tsdf, self.pose, self.bbox[:, 0], self.bbox[:, 1])

    def simulations(self, rotations: int = 1) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """``(theta (R S M, 7), x (R S M, 1), contexts (R S, C), context_index (R S M,))``, the
        arguments of ``ManifoldNRE.append_simulations(theta, x, contexts, context_index)``.

        Args:
            rotations: R in {1, 2, 4}: also the scenes turned by multiples of 2 pi / R about
                the vertical axis (:func:`rotate_scenes`), each a scene of its own.
        """
        if rotations not in (1, 2, 4):
            raise ValueError(f"rotations must be 1, 2 or 4, got {rotations}")
        s, m = self.success.shape
        thetas, contexts = [], []
        for r in range(rotations):
            grid, pose, bbox, grasps = rotate_scenes(r * 4 // rotations, self.tsdf, self.pose,
                                                     self.bbox, self.grasps)
            thetas.append(torch.as_tensor(grasps.reshape(s * m, 7)))
            contexts.append(pack_context(grid, pose, bbox[:, 0], bbox[:, 1]))
        x = torch.as_tensor(self.success.reshape(s * m, 1).astype(np.float32))
        index = torch.arange(rotations * s).repeat_interleave(m)
        return torch.cat(thetas), x.repeat(rotations, 1), torch.cat(contexts), index

    def __getitem__(self, j: int) -> SceneBatch:
        return self._batch(np.array([j]))

    def _batch(self, scenes: np.ndarray) -> SceneBatch:
        m = self.success.shape[1]
        contexts = pack_context(self.tsdf[scenes], self.pose[scenes], self.bbox[scenes, 0],
                                self.bbox[scenes, 1])
        theta = torch.as_tensor(self.grasps[scenes].reshape(-1, 7))
        x = torch.as_tensor(self.success[scenes].reshape(-1, 1).astype(np.float32))
        return SceneBatch(contexts, theta, x, torch.arange(len(scenes)).repeat_interleave(m))

    def batches(self, scenes_per_batch: int, seed: int = 0,
                shuffle: bool = True) -> Iterator[SceneBatch]:
        """Batches of ``scenes_per_batch`` whole scenes (in a seeded random order)."""
        if scenes_per_batch < 1:
            raise ValueError(f"scenes_per_batch must be >= 1, got {scenes_per_batch}")
        order = np.arange(len(self))
        if shuffle:
            order = np.random.default_rng(seed).permutation(order)
        for b in range(0, len(order), scenes_per_batch):
            yield self._batch(order[b : b + scenes_per_batch])

    def reason_counts(self) -> dict[str, int]:
        """Number of grasps per outcome reason."""
        counts = Counter(REASONS[int(r)] for r in self.reason.ravel())
        return {r: counts[r] for r in REASONS}
