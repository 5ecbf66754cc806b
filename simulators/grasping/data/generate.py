r"""Generation of the training data (``sbi-grasp generate``): simulate scenes and their prior
grasps, and store them by scene in shards (:mod:`simulators.grasping.data.shards`).

For scene :math:`j` (seed ``scene_seed(j)``) the simulator draws the latent :math:`z`, renders
the depth images and fuses :math:`V`; then :math:`M` grasps :math:`h_{jk} \sim p(h \mid V_j)`
are drawn and simulated, :math:`S_{jk} \sim p(S \mid h_{jk}, z_j)`.

A run never loses data silently:

1. the config and the object set are validated (a folder's objects are all read and checked)
   before anything is written;
2. the folder is locked (:mod:`simulators.grasping.data.lock`): a second generator on it is
   refused, a lock left by a dead process is taken over;
3. ``dataset.json`` is written with ``complete: false``, leftover temporary files of a killed
   run are removed, and the missing shards are simulated by an executor
   (:mod:`simulators.grasping.data.executors`) and written, each atomically, as they finish:
   its volume file into the ``volumes/`` cache, then its label shard (the shard is done once
   its label shard exists; a folder whose label shards were committed and whose cache is gone
   resumes with the shards that are missing, on any machine);
4. a scene whose TSDF shows no object is skipped and its seed recorded; any other error stops the
   run (the shards written so far stay and are resumed later) and names the scene's object;
5. once every shard exists, ``dataset.json`` gets the summary and ``complete: true``, unless no
   scene at all was kept: that is an error, and the dataset stays incomplete.
"""

from __future__ import annotations

import dataclasses
import os
from collections import Counter
from dataclasses import asdict
from pathlib import Path

from simulators.grasping.data.card import write_dataset_card
from simulators.grasping.data.costs import CostLog, summarize_costs
from simulators.grasping.data.executors import (
    GenerationError,
    available_cores,
    check_executor,
    open_objects,
    run_shards,
)
from simulators.grasping.data.lock import DatasetLock
from simulators.grasping.data.provenance import code_version
from simulators.grasping.data.shards import (
    DatasetConfig,
    dataset_header,
    read_config,
    read_json,
    read_shard,
    read_shard_with_stamps,
    shard_path,
    write_bytes_atomic,
    write_json_atomic,
)
from simulators.grasping.data.volumes import VOLUMES, volume_path
from simulators.grasping.hand.trial import REASONS

__all__ = ["generate_dataset", "summarize_dataset", "GenerationError"]


def generate_dataset(
    root: str | os.PathLike,
    config: DatasetConfig | None = None,
    max_shards: int | None = None,
    shards: range | None = None,
    show_progress: bool = True,
    simulator=None,
    executor: str = "local",
    workers: int | None = None,
    address: str | None = None,
) -> dict:
    """Generate (or resume) a dataset in the folder ``root`` (the steps: module docstring).

    Args:
        root: the dataset folder (created).
        config: what to generate; a folder holding another config is refused.
        shards: the shard indices this run may write (e.g. ``range(0, 400)`` on one machine and
            ``range(400, 800)`` on another, each committing its own, so that two machines never
            write the same shard); None: all of them.
        max_shards: write at most this many new shards, then return (to budget a run or to
            test resuming); ``None`` writes all missing ones.
        show_progress: a tqdm bar over scenes, advanced as shards finish.
        simulator: a ``GraspSimulator`` on the config's object set to run on, in this process.
        executor: ``"local"`` (a process pool, the default) or ``"ray"``
            (:mod:`~simulators.grasping.data.executors`).
        workers: processes of the pool, or CPUs of a local Ray instance (default: all cores).
        address: the address of a Ray cluster to join (``executor="ray"``).

    Returns:
        The summary (also written to ``dataset.json`` once every shard exists): scenes, grasps,
        skipped seeds, success rate, outcome-reason counts, ``complete``.

    Raises:
        ValueError: a bad config or executor option, ``root`` holds a dataset with a different
            config, or a corrupt shard. ``objects.ObjectFileError``: a folder's object cannot be
            used. ``lock.DatasetLockedError``: another generator is writing ``root``.
        GenerationError: a scene failed (its object is named), or the run kept no scene.
    """
    from tqdm.auto import tqdm

    config = config or DatasetConfig()
    if not isinstance(config, DatasetConfig):
        raise ValueError(f"config must be a DatasetConfig, got {type(config).__name__}")
    check_executor(executor, workers, address, simulator)
    if max_shards is not None and int(max_shards) < 0:
        raise ValueError(f"max_shards must be >= 0, got {max_shards}")
    wanted = range(config.num_shards) if shards is None else shards
    if not isinstance(wanted, range) or wanted.step != 1 or wanted.start < 0:
        raise ValueError(f"shards must be a range of shard indices, got {shards!r}")
    if wanted.stop > config.num_shards:
        raise ValueError(
            f"shards {wanted.start}:{wanted.stop} run past the dataset's {config.num_shards} "
            "shards (raise --scenes to extend it)"
        )
    if simulator is None:
        open_objects(config)  # a folder's objects are checked here, before anything is written
    code_version()  # the code this process imported: read before a later commit can move HEAD
    root = Path(root)
    if root.exists() and not root.is_dir():
        raise ValueError(f"{str(root)!r} exists and is not a folder")
    root.mkdir(parents=True, exist_ok=True)
    with DatasetLock(root):
        _start(root, config)
        missing = [k for k in wanted if not shard_path(root, k).is_file()]
        todo = missing if max_shards is None else missing[: int(max_shards)]
        bar = tqdm(
            total=sum(len(config.shard_scenes(k)) for k in todo),
            unit="scene",
            desc=f"generating {root.name}",
            disable=not show_progress,
        )
        try:
            results = run_shards(config, todo, executor, workers, address, simulator)
            run_workers = 1 if simulator is not None else int(workers or available_cores())
            costs = CostLog(root, min(run_workers, max(len(todo), 1)), config.trial_version)
            try:
                for shard, (labels, volumes), cost in results:
                    # the volumes first: a label shard on disk is a finished shard
                    volume_file = volume_path(root, shard)
                    volume_file.parent.mkdir(exist_ok=True)
                    write_bytes_atomic(volume_file, volumes)
                    write_bytes_atomic(shard_path(root, shard), labels)
                    seeds = len(config.shard_scenes(shard))
                    kept = len(read_shard(shard_path(root, shard), keys=("seeds",))["seeds"])
                    costs.record(shard, seeds, kept, cost)
                    bar.update(seeds)
            finally:
                results.close()  # stops the workers if a shard failed
        finally:
            bar.close()
        return summarize_dataset(root, require_scenes=True)


def _start(root: Path, config: DatasetConfig) -> None:
    """Check or write ``dataset.json``; remove temporary files left by a killed run."""
    if (root / "dataset.json").is_file():
        existing = read_config(root)
        if existing != config and not _extends(root, existing, config):
            raise ValueError(
                f"{str(root)!r} holds a dataset with a different config "
                f"({existing}; asked for {config}): use another folder or the same options "
                "(only the number of scenes may grow)"
            )
    else:
        write_json_atomic(root / "dataset.json", {**dataset_header(config), "complete": False})
    for tmp in [
        *root.glob("*.tmp"),
        *(root / VOLUMES).glob("*.tmp"),
    ]:  # only the lock's holder writes here: these are orphans
        tmp.unlink(missing_ok=True)


def _extends(root: Path, existing: DatasetConfig, config: DatasetConfig) -> bool:
    """Whether ``config`` asks for more scenes of the dataset ``existing`` and nothing else; if
    so, ``dataset.json`` is updated to the larger count (the shards on disk stay valid: a shard
    is a function of the config without the count and of its index)."""
    if not (config.num_scenes > existing.num_scenes
            and dataclasses.replace(existing, num_scenes=config.num_scenes) == config):  # fmt: skip
        return False
    if existing.num_scenes % existing.scenes_per_shard:
        raise ValueError(
            f"{str(root)!r} ends with a shard of {existing.num_scenes % existing.scenes_per_shard}"
            f" scenes, fewer than scenes_per_shard = {existing.scenes_per_shard}; a dataset "
            "grows from whole shards only"
        )
    meta = read_json(root / "dataset.json")
    header = {k: meta[k] for k in ("format", "environment") if k in meta}
    write_json_atomic(
        root / "dataset.json", {"config": asdict(config), **header, "complete": False}
    )
    return True


def summarize_dataset(root: str | os.PathLike, require_scenes: bool = False) -> dict:
    """Summary of the shards on disk (and ``dataset.json`` updated when all exist).

    Args:
        root: the dataset folder.
        require_scenes: raise :class:`GenerationError` if every shard exists but none holds a
            scene (``dataset.json`` then stays ``complete: false``).
    """
    root = Path(root)
    config = read_config(root)
    present = [k for k in range(config.num_shards) if shard_path(root, k).is_file()]
    counts: Counter = Counter()
    codes: Counter = Counter()
    scenes = grasps = 0
    skipped: list[int] = []
    for k in present:
        shard, stamps = read_shard_with_stamps(
            shard_path(root, k), keys=("seeds", "reason", "skipped")
        )
        scenes += len(shard["seeds"])
        codes[stamps.code] += len(shard["seeds"])
        grasps += shard["reason"].size
        counts.update(REASONS[int(r)] for r in shard["reason"].ravel())
        skipped += [int(s) for s in shard["skipped"]]
    header = read_json(root / "dataset.json")
    summary = {
        "config": asdict(config),
        "format": header.get("format"),
        "environment": header.get("environment"),
        "complete": len(present) == config.num_shards,
        "shards": len(present),
        "scenes": scenes,
        "grasps": grasps,
        "skipped_seeds": skipped,
        "success_rate": counts["success"] / grasps if grasps else 0.0,
        "reasons": {r: counts[r] for r in REASONS},
        "codes": dict(sorted(codes.items())),
        "cost": summarize_costs(root),
    }
    if summary["complete"] and scenes == 0:
        summary["complete"] = False
        if require_scenes:
            raise GenerationError(
                f"the generation in {str(root)!r} kept no scene: the TSDF of all "
                f"{len(skipped)} scene seeds showed no object (object set "
                f"{config.object_set!r}); check that its objects are visible on the table"
            )
    if summary["complete"]:
        write_json_atomic(root / "dataset.json", summary)
    write_dataset_card(root, summary)
    return summary
