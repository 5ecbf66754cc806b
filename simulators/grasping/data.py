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

__all__ = ["DatasetConfig", "scene_seed", "generate_dataset", "GraspDataset", "SceneBatch"]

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
        config: its :class:`DatasetConfig`; ``seeds (S,)``, ``tsdf (S, N, N, N)``,
        ``pose (S, 4)``, ``bbox (S, 2, 3)``, ``grasps (S, M, 7)``, ``success (S, M)``,
        ``reason (S, M)``, ``objects (S,)``: the shards' arrays concatenated in scene order.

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

    def simulations(self) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """``(theta (S M, 7), x (S M, 1), contexts (S, C), context_index (S M,))``, the
        arguments of ``ManifoldNRE.append_simulations(theta, x, contexts, context_index)``."""
        s, m = self.success.shape
        theta = torch.as_tensor(self.grasps.reshape(s * m, 7))
        x = torch.as_tensor(self.success.reshape(s * m, 1).astype(np.float32))
        index = torch.arange(s).repeat_interleave(m)
        return theta, x, self.contexts(), index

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
