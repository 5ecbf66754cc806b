r"""Where the shards are simulated: in this process, a local process pool, or a Ray cluster.

The unit of work is one shard: :func:`simulate_shard` ``(config, k) -> (labels, volumes)`` is a
pure function of the config and the shard index (every scene and its grasps are seeded by the
scene seed; a trial is a pure function of (h, scene)), and returns the bytes of the label shard
(:func:`~simulators.grasping.data.shards.encode_shard`) and of its volume file
(:func:`~simulators.grasping.data.volumes.encode_volumes`). The executors only decide where it runs;
the driver writes each shard as it arrives. So every executor writes the same files, byte for
byte, and a run stopped at any point resumes from the shards on disk.

- ``"local"`` (default): a pool of ``workers`` processes (default: all cores), started with
  ``spawn`` (a fork of a process holding PyBullet or OpenMP state is not safe); one worker is this
  process itself, with no pool. As with any ``spawn`` pool, a script that calls
  ``generate_dataset`` must do so under ``if __name__ == "__main__":``.
- ``"ray"``: Ray's task API, one task per shard with ``num_cpus=1`` (a task lost with its node is
  rerun, up to 3 times; an error inside a task stops the run). If this process has already
  connected to Ray, that connection is used. Otherwise, with ``address`` it joins a running
  cluster (``ray start --head`` on one machine, ``ray start --address ...`` on the others; this
  package must be installed on every node and the dataset's object set readable there), and
  without it, it starts a local instance of ``workers`` CPUs and shuts it down afterwards.

Each worker process keeps one ``GraspSimulator`` per object set for all its shards, with one
torch thread.

Only "the TSDF shows no object" (``perception.tsdf.NoObjectError``) and "V leaves no room for
the open hand" (``feasible.NoFeasibleGraspError``: the default prior p(h | V) is empty, so the
scene has no grasp to simulate) skip a scene, and the skipped seeds are recorded; any other
error stops the run with a :class:`GenerationError` naming the scene, its seed and its object.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterable, Iterator

import numpy as np
import torch

from simulators.grasping.data.costs import ShardCost
from simulators.grasping.data.provenance import code_version
from simulators.grasping.data.shards import DatasetConfig, encode_shard, scene_seed
from simulators.grasping.data.volumes import encode_volumes
from simulators.grasping.hand.trial import REASONS
from simulators.grasping.hand.version import trial_version
from simulators.grasping.perception.tsdf import NoObjectError
from simulators.grasping.prior.feasible import NoFeasibleGraspError
from simulators.grasping.simulator import GraspSimulator
from simulators.grasping.world.objects import object_set

__all__ = [
    "EXECUTORS",
    "GenerationError",
    "simulate_scene",
    "simulate_shard",
    "timed_shard",
    "check_executor",
    "run_shards",
    "open_objects",
    "simulator_for",
    "init_worker",
]

EXECUTORS = ("local", "ray")

_SIMULATORS: dict[tuple, GraspSimulator] = {}  # one per object set, per worker process


class GenerationError(RuntimeError):
    """A scene failed for another reason than an empty TSDF; the message names its object."""


def open_objects(config: DatasetConfig):
    """The config's object set (a folder's objects are all read, and checked against the
    config's hand, now)."""
    return object_set(
        config.object_set, scale=config.object_scale, fit=config.fit_objects, hand=config.hand
    )


def simulator_for(config: DatasetConfig) -> GraspSimulator:
    """This process's simulator on the config's object set with its hand (one per set and
    hand, kept)."""
    key = (config.object_set, config.object_scale, config.fit_objects, config.hand)
    if key not in _SIMULATORS:
        torch.set_num_threads(1)
        _SIMULATORS[key] = GraspSimulator(open_objects(config), hand=config.hand)
    return _SIMULATORS[key]


def _shows_no_object(err: BaseException) -> bool:
    """Whether ``err`` is, or was raised from, a :class:`NoObjectError`."""
    seen = set()
    while err is not None and id(err) not in seen:
        if isinstance(err, NoObjectError):
            return True
        seen.add(id(err))
        err = err.__cause__ or err.__context__
    return False


def _object_name(sim: GraspSimulator, seed: int) -> str:
    """The object of scene ``seed``, for an error message (best effort: it may be the cause)."""
    try:
        from simulators.grasping.world.scene import sample_latent

        return sample_latent(int(seed), sim.objects, sim.config.scene).object_name
    except Exception as err:  # the object itself may be what fails to build
        return f"unknown ({type(err).__name__}: {err})"


def simulate_scene(sim: GraspSimulator, seed: int, num_grasps: int) -> dict | None:
    """One scene and its M simulated prior grasps, or None if its TSDF shows no object or
    leaves no room for the open hand.

    The grasps are drawn with torch's generator seeded by the scene seed.

    Raises:
        GenerationError: anything else went wrong (the message names the object).
    """
    try:
        scene = sim.sample_scene(seed)
    except Exception as err:
        if _shows_no_object(err):
            return None
        raise GenerationError(
            f"scene seed {seed} (object {_object_name(sim, seed)}) failed while sampling the "
            f"scene: {type(err).__name__}: {err}"
        ) from err
    try:
        hs = sim.prior_grasps(scene, num_grasps, seed)
    except NoFeasibleGraspError:
        return None
    except Exception as err:
        raise GenerationError(
            f"scene seed {seed} (object {scene.latent.object_name}) failed while drawing its "
            f"grasps: {type(err).__name__}: {err}"
        ) from err
    try:
        outcomes = sim.simulate_many(hs, scene)
    except Exception as err:
        raise GenerationError(
            f"scene seed {seed} (object {scene.latent.object_name}) failed while simulating "
            f"its grasps: {type(err).__name__}: {err}"
        ) from err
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


def simulate_shard(
    config: DatasetConfig, shard: int, simulator: GraspSimulator | None = None
) -> tuple[bytes, bytes]:
    """The bytes of shard ``shard`` of ``config``: its label shard and its volume file
    (module docstring).

    Args:
        config: the dataset's config.
        shard: the shard index.
        simulator: a simulator on the config's object set (default: this process's own).
    """
    sim = simulator if simulator is not None else simulator_for(config)
    running = trial_version(sim.config.trial, sim.config.hand)
    if running != config.trial_version:
        raise ValueError(
            f"the dataset's labels come from trial {config.trial_version}, the simulator runs "
            f"trial {running}: a shard of it would mix two trials' labels; generate into "
            "another folder"
        )
    scenes, skipped = [], []
    for j in config.shard_scenes(shard):
        seed = scene_seed(config.seed, j)
        scene = simulate_scene(sim, seed, config.grasps_per_scene)
        if scene is None:
            skipped.append(seed)
        else:
            scenes.append(scene)
    labels = encode_shard(
        scenes, skipped, config.grasps_per_scene, config.trial_version, code_version()
    )
    volumes = encode_volumes([s["seed"] for s in scenes], [s["tsdf"] for s in scenes],
                             sim.config.resolution)  # fmt: skip
    return labels, volumes


def timed_shard(
    config: DatasetConfig, shard: int, simulator: GraspSimulator | None = None
) -> tuple[tuple[bytes, bytes], ShardCost]:
    """:func:`simulate_shard` and what it cost the process that ran it (CPU and wall s)."""
    wall, cpu = time.perf_counter(), time.process_time()
    data = simulate_shard(config, shard, simulator)
    return data, ShardCost(time.process_time() - cpu, time.perf_counter() - wall)


#: What the executors yield: (shard, (label bytes, volume bytes), its cost).
Finished = tuple[int, tuple[bytes, bytes], ShardCost]


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity where the system has one)."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return os.cpu_count() or 1


def init_worker() -> None:
    """A worker process's set-up: one thread for OpenMP and torch, and the version of the code
    it imported, read now (a commit made while it runs does not rename its shards' code)."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    torch.set_num_threads(1)
    code_version()


def _in_process(config, shards, simulator) -> Iterator[Finished]:
    for k in shards:
        yield k, *timed_shard(config, k, simulator)


def _shard_task(task: tuple[DatasetConfig, int]) -> Finished:
    config, shard = task
    return shard, *timed_shard(config, shard)


def _process_pool(config, shards, workers) -> Iterator[Finished]:
    import multiprocessing as mp

    pool = mp.get_context("spawn").Pool(workers, initializer=init_worker)
    finished = False
    try:
        yield from pool.imap_unordered(_shard_task, [(config, k) for k in shards])
        finished = True
    finally:
        if finished:
            pool.close()
        else:  # an error or an interruption: stop the shards in flight at once
            pool.terminate()
        pool.join()


def _ray(config, shards, workers, address) -> Iterator[Finished]:
    import ray

    own = not ray.is_initialized()
    if own:
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    try:
        # a shard is a pure function of its index: rerunning one lost with its node is safe
        task = ray.remote(num_cpus=1, max_retries=3)(timed_shard)
        refs = {task.remote(config, k): k for k in shards}
        try:
            while refs:
                done, _ = ray.wait(list(refs), num_returns=1)
                k = refs.pop(done[0])
                yield k, *ray.get(done[0])
        finally:
            for ref in refs:
                ray.cancel(ref, force=True)
    finally:
        if own:
            ray.shutdown()


def check_executor(
    executor: str,
    workers: int | None = None,
    address: str | None = None,
    simulator: GraspSimulator | None = None,
) -> None:
    """Raise ValueError for an unknown executor or options that do not go with it."""
    if executor not in EXECUTORS:
        raise ValueError(f"unknown executor {executor!r}; valid: {EXECUTORS}")
    if workers is not None and (
        isinstance(workers, bool) or not isinstance(workers, int) or workers < 1
    ):
        raise ValueError(f"workers must be an int >= 1, got {workers!r}")
    if address and executor != "ray":
        raise ValueError("address is for the ray executor only")
    if simulator is not None and executor != "local":
        raise ValueError("a simulator of this process can only run the local executor")
    if executor == "ray":
        try:
            import ray  # noqa: F401
        except ImportError as err:
            raise ValueError(
                "the ray executor needs Ray: pip install 'sbi-manifold[grasping]' "
                "(or pip install ray)"
            ) from err


def run_shards(
    config: DatasetConfig,
    shards: Iterable[int],
    executor: str = "local",
    workers: int | None = None,
    address: str | None = None,
    simulator: GraspSimulator | None = None,
) -> Iterator[Finished]:
    """Simulate ``shards`` of ``config``: an iterator of ``(shard, (labels, volumes), cost)`` in
    the order they finish (closing it early stops the workers; ``cost``: :func:`timed_shard`).

    Args:
        config: the dataset's config.
        shards: shard indices to simulate.
        executor: ``"local"`` or ``"ray"`` (module docstring).
        workers: processes (local) or CPUs of a local Ray instance (default: all cores).
        address: a Ray cluster's address (``"auto"``, ``"ray://host:10001"``, ``"host:6379"``).
        simulator: run in this process on this simulator (local executor only).

    Raises:
        ValueError: an unknown executor or a bad number of workers.
    """
    check_executor(executor, workers, address, simulator)
    shards = list(shards)
    workers = int(workers or available_cores())
    if executor == "ray":
        return _ray(config, shards, workers, address)
    if simulator is not None or workers == 1 or len(shards) <= 1:
        return _in_process(config, shards, simulator)
    return _process_pool(config, shards, min(workers, len(shards)))
