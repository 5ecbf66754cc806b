"""Grasp datasets: seeded, sharded, atomic and resumable; loading by scene; runs that must fail."""

import dataclasses
import json
import re
import shutil

import numpy as np
import pytest
import torch

from simulators.grasping import GraspSimulator
from simulators.grasping.context import context_dim
from simulators.grasping.data import shards as data_module
from simulators.grasping.data.costs import read_costs
from simulators.grasping.data.dataset import GraspDataset
from simulators.grasping.data.executors import open_objects
from simulators.grasping.data.generate import GenerationError, generate_dataset
from simulators.grasping.data.lock import DatasetLockedError
from simulators.grasping.data.shards import DatasetConfig
from simulators.grasping.data.sources import VolumeMismatchError
from simulators.grasping.data.volumes import encode_npz, encode_volumes, read_volumes, volume_path
from simulators.grasping.hand.trial import REASONS
from simulators.grasping.world import meshes
from simulators.grasping.world.meshes import hull_mesh
from simulators.grasping.world.objects import ObjectFileError, ObjectSet, ObjectSpec, make_spec
from simulators.grasping.world.primitives import box_points

CONFIG = DatasetConfig(num_scenes=3, grasps_per_scene=6, scenes_per_shard=1, seed=7)
ARRAYS = ("seeds", "tsdf", "pose", "bbox", "grasps", "success", "reason", "objects")


@pytest.fixture(scope="module")
def sim():
    with GraspSimulator("train") as simulator:
        yield simulator


@pytest.fixture(scope="module")
def full(tmp_path_factory, sim):
    root = tmp_path_factory.mktemp("full")
    summary = generate_dataset(root, CONFIG, show_progress=False, simulator=sim)
    return root, summary


def _same(a: GraspDataset, b: GraspDataset) -> bool:
    return all(np.array_equal(getattr(a, k), getattr(b, k)) for k in ARRAYS)


def test_summary_and_files(full):
    root, summary = full
    assert summary["complete"] and summary["shards"] == 3
    assert summary["scenes"] + len(summary["skipped_seeds"]) == 3
    assert summary["grasps"] == 6 * summary["scenes"]
    assert sum(summary["reasons"].values()) == summary["grasps"]
    assert set(summary["reasons"]) == set(REASONS)
    assert sorted(p.name for p in root.iterdir()) == [
        "DATASET.md",  # the dataset card
        "costs",  # what each shard cost, a file per run
        "dataset.json",
        "shard-00000.npz",
        "shard-00001.npz",
        "shard-00002.npz",
        "volumes",  # the cache of V, beside the label shards
    ]
    assert sorted(p.name for p in (root / "volumes").iterdir()) == [
        "shard-00000.npz",
        "shard-00001.npz",
        "shard-00002.npz",
    ]
    meta = json.loads((root / "dataset.json").read_text())
    assert meta["complete"] is True and meta["format"] == 2 and "pybullet" in meta["environment"]
    for k in range(3):  # labels without V: a few KB a scene
        scenes = len(data_module.read_shard(root / f"shard-{k:05d}.npz")["seeds"])
        assert (root / f"shard-{k:05d}.npz").stat().st_size <= 1500 + 2500 * scenes


def test_every_written_shard_records_its_cost(full, tmp_path):
    """One record per shard in the run's own file (CPU and wall seconds, seeds and kept
    scenes, workers, trial, machine), summed into scene seeds per CPU-hour on the card; a
    truncated last line (a run killed while writing) is dropped, a broken line elsewhere is an
    error naming its file and line."""
    root, summary = full
    records, truncated = read_costs(root)
    assert truncated == 0 and len(list((root / "costs").glob("*.jsonl"))) == 1
    assert sorted(r["shard"] for r in records) == [0, 1, 2]
    for r in records:
        assert r["seeds"] == 1 and r["scenes"] == len(
            data_module.read_shard(root / f"shard-{r['shard']:05d}.npz", keys=("seeds",))["seeds"]
        )
        assert 0 < r["cpu_seconds"] and 0 < r["wall_seconds"]
        assert r["workers"] == 1 and r["trial"] == CONFIG.trial_version and r["machine"]
    cost = summary["cost"]
    hours = sum(r["cpu_seconds"] for r in records) / 3600
    assert cost["shards"] == 3 and cost["seeds_per_cpu_hour"] == pytest.approx(3 / hours, 0.01)
    assert "scene seeds per CPU-hour" in (root / "DATASET.md").read_text()
    copy = tmp_path / "copy"
    shutil.copytree(root / "costs", copy / "costs")
    log = next((copy / "costs").glob("*.jsonl"))
    log.write_text(log.read_text() + '{"shard": 3, "see')  # killed mid-line
    assert read_costs(copy) == (records, 1)
    lines = log.read_text().split("\n")
    log.write_text("\n".join([lines[0], "{broken", *lines[1:]]))
    with pytest.raises(ValueError, match=r"line 2: not a shard's cost record"):
        read_costs(copy)


def test_interrupted_then_resumed_equals_one_run(tmp_path, full, sim):
    root, _ = full
    part = tmp_path / "part"
    first = generate_dataset(part, CONFIG, max_shards=1, show_progress=False, simulator=sim)
    assert not first["complete"] and first["shards"] == 1
    with pytest.raises(ValueError, match="incomplete"):
        GraspDataset(part)
    assert len(GraspDataset(part, allow_incomplete=True)) <= 1
    done = generate_dataset(part, CONFIG, show_progress=False, workers=1)  # a fresh simulator
    assert done["complete"]
    assert _same(GraspDataset(part), GraspDataset(root))
    for k in range(3):
        name = f"shard-{k:05d}.npz"
        assert (part / name).read_bytes() == (root / name).read_bytes()


def test_write_is_atomic(tmp_path, sim, monkeypatch):
    def broken(fd):
        raise OSError("disk full")

    monkeypatch.setattr(data_module.os, "fsync", broken)
    with pytest.raises(OSError, match="disk full"):
        generate_dataset(tmp_path, CONFIG, show_progress=False, simulator=sim)
    assert not list(tmp_path.glob("shard-*"))  # no shard, and the half-written .tmp removed
    assert not (tmp_path / "generate.lock").exists()


def _scenes(root, k: int) -> tuple[list[dict], list[int]]:
    """The scenes of shard k as the generator hands them to encode_shard, V from the cache."""
    arrays = data_module.read_shard(root / f"shard-{k:05d}.npz")
    _, grids = read_volumes(root / "volumes" / f"shard-{k:05d}.npz")
    scenes = [
        {
            "seed": arrays["seeds"][i],
            "tsdf": grids[i],
            "pose": arrays["pose"][i],
            "bbox": arrays["bbox"][i],
            "grasps": arrays["grasps"][i],
            "success": arrays["success"][i],
            "reason": arrays["reason"][i],
            "object": arrays["objects"][i],
        }
        for i in range(len(arrays["seeds"]))
    ]
    return scenes, [int(s) for s in arrays["skipped"]]


def test_shard_bytes_depend_on_the_data_alone(full):
    root, _ = full
    scenes, skipped = _scenes(root, 0)
    arrays, stamps = data_module.read_shard_with_stamps(root / "shard-00000.npz", ("seeds",))
    assert stamps == data_module.read_shard_stamps(root / "shard-00000.npz")
    assert arrays["seeds"].tolist() == [s["seed"] for s in scenes]
    data = data_module.encode_shard(scenes, skipped, 6, stamps.trial, stamps.code)
    assert data == (root / "shard-00000.npz").read_bytes()  # no timestamp, no process id
    volumes = encode_volumes([s["seed"] for s in scenes], [s["tsdf"] for s in scenes], 40)
    assert volumes == (root / "volumes" / "shard-00000.npz").read_bytes()
    empty = data_module.encode_shard([], [5, 6], 6)
    path = root.parent / "empty.npz"
    path.write_bytes(empty)
    read = data_module.read_shard(path)
    assert read["digests"].shape == (0,) and read["skipped"].tolist() == [5, 6]


def test_label_shards_and_rebuilt_volumes_give_the_one_shot_arrays(full, tmp_path):
    """What is committed (dataset.json and the label shards) and volumes remade from the seeds
    give the training arrays of the run that kept its volumes, byte for byte."""
    import shutil

    root, _ = full
    committed = tmp_path / "committed"
    committed.mkdir()
    for path in [root / "dataset.json", *sorted(root.glob("shard-*.npz"))]:
        shutil.copy(path, committed / path.name)
    with pytest.raises(ValueError, match="rebuild=True"):
        GraspDataset(committed, rebuild=False)
    rebuilt, original = GraspDataset(committed, show_progress=False), GraspDataset(root)
    for key in (*ARRAYS, "digests"):
        a, b = getattr(rebuilt, key), getattr(original, key)
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), key
    for k in range(3):  # the rebuilt cache is the generator's, byte for byte
        name = f"volumes/shard-{k:05d}.npz"
        assert (committed / name).read_bytes() == (root / name).read_bytes()
    # an altered cache, or a V that cannot be remade as it was generated, is named
    k = next(
        k for k in range(3) if len(data_module.read_shard(root / f"shard-{k:05d}.npz")["seeds"])
    )
    seeds, grids = read_volumes(committed / "volumes" / f"shard-{k:05d}.npz")
    grids[0, 0, 0, 0] += 0.5
    (committed / "volumes" / f"shard-{k:05d}.npz").write_bytes(
        encode_volumes(list(seeds), list(grids), 40)
    )
    with pytest.raises(VolumeMismatchError, match=rf"scene seed {seeds[0]} .*cache.*delete"):
        GraspDataset(committed)
    (committed / "volumes" / f"shard-{k:05d}.npz").unlink()
    scenes, skipped = _scenes(root, k)
    scenes[0]["tsdf"] = grids[0]  # a label shard whose digest another V gave
    trial = data_module.read_shard_stamps(root / f"shard-{k:05d}.npz").trial
    data_module.write_shard(committed / f"shard-{k:05d}.npz", scenes, skipped, 6, trial)
    with pytest.raises(VolumeMismatchError, match=rf"scene seed {seeds[0]} .*rebuilt.*differs"):
        GraspDataset(committed, show_progress=False)


def test_dataset_shapes_and_batches(full):
    root, _ = full
    ds = GraspDataset(root)
    s = len(ds)
    theta, x, contexts, index = ds.simulations()
    assert theta.shape == (6 * s, 7) and x.shape == (6 * s, 1)
    assert contexts.shape == (s, context_dim(40)) and index.shape == (6 * s,)
    torch.testing.assert_close(theta[:, 3:].norm(dim=1), torch.ones(6 * s))
    assert float(x.sum()) == float(ds.success.sum())
    batches = list(ds.batches(2, seed=0))
    assert [len(b.contexts) for b in batches] == [min(2, s - i) for i in range(0, s, 2)]
    for b in batches:
        assert b.theta.shape[0] == 6 * len(b.contexts)
        assert torch.equal(torch.bincount(b.context_index), torch.full((len(b.contexts),), 6))
    assert sum(ds.reason_counts().values()) == 6 * s
    assert ds[0].contexts.shape == (1, context_dim(40))


def test_seeds_decide_the_data(tmp_path, full, sim):
    root, _ = full
    other = DatasetConfig(num_scenes=1, grasps_per_scene=6, scenes_per_shard=1, seed=8)
    generate_dataset(tmp_path, other, show_progress=False, simulator=sim)
    a, b = GraspDataset(tmp_path), GraspDataset(root)
    assert not np.array_equal(a.grasps[0], b.grasps[0])


def test_other_config_in_the_same_folder_is_refused(full, sim):
    root, _ = full
    for other in (
        DatasetConfig(num_scenes=3, grasps_per_scene=5, scenes_per_shard=1, seed=7),
        DatasetConfig(num_scenes=2, grasps_per_scene=6, scenes_per_shard=1, seed=7),  # fewer
    ):
        with pytest.raises(ValueError, match="different config"):
            generate_dataset(root, other, show_progress=False, simulator=sim)


def test_corrupt_shard_raises_a_clear_error(tmp_path, full):
    root, _ = full
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    shard = copy / "shard-00001.npz"
    shard.write_bytes(shard.read_bytes()[:200])  # truncated
    with pytest.raises(ValueError, match="shard-00001.npz.*corrupt"):
        GraspDataset(copy)
    with pytest.raises(FileNotFoundError, match="dataset.json"):
        GraspDataset(tmp_path / "nothing")


@pytest.mark.parametrize(
    "key, change, problem",
    [
        ("grasps", lambda g: g[:, :3], r"grasps has shape \(1, 3, 7\), the dataset's config"),
        ("grasps", lambda g: np.where(np.arange(7) == 0, np.nan, g), "NaN or infinite"),
        ("grasps", lambda g: np.concatenate([g[..., :3], 2 * g[..., 3:]], -1), "not unit norm"),
        ("pose", lambda p: np.full_like(p, np.inf), "NaN or infinite"),
        ("reason", lambda r: np.full_like(r, len(REASONS)), "not an index into"),
        ("bbox", lambda b: b[:, ::-1], "low corner above its high corner"),
        ("success", lambda y: ~y.astype(bool), "success disagrees with its reason"),
    ],
)
def test_a_shard_whose_arrays_break_the_config_is_named(tmp_path, full, key, change, problem):
    """A readable shard with arrays that cannot be the dataset's is refused, not trained on."""
    root, _ = full
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    path = copy / "shard-00001.npz"
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    arrays[key] = np.ascontiguousarray(change(arrays[key])).astype(arrays[key].dtype)
    path.write_bytes(encode_npz(arrays, compresslevel=6))
    with pytest.raises(ValueError, match=f"shard-00001.npz' is corrupt: .*{problem}"):
        GraspDataset(copy, show_progress=False)


def test_quarter_turns_match_the_turned_tsdf(full):
    from sbi_manifold.rotations import quaternion_to_matrix
    from simulators.grasping.data.dataset import rotate_scenes
    from simulators.grasping.perception.tsdf import TSDFVolume

    ds = GraspDataset(full[0])
    for k in range(4):
        grid, pose, bbox, grasps = rotate_scenes(k, ds.tsdf, ds.pose, ds.bbox, ds.grasps)
        volume = TSDFVolume.from_grid(grid[0])
        np.testing.assert_allclose(volume.object_pose(), pose[0], atol=1e-5)
        low, high = volume.object_bbox()
        np.testing.assert_allclose(np.stack([low, high]), bbox[0], atol=1e-9)
        turn = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
        turn_k = np.linalg.matrix_power(turn, k)
        before = quaternion_to_matrix(ds.grasps[0, 0, 3:].astype(float))
        after = quaternion_to_matrix(grasps[0, 0, 3:].astype(float))
        np.testing.assert_allclose(after, turn_k @ before, atol=1e-5)
        np.testing.assert_allclose(grasps[0, :, :3], ds.grasps[0, :, :3] @ turn_k.T, atol=1e-6)
    full_turn = (ds.tsdf, ds.pose, ds.bbox, ds.grasps)
    for _ in range(4):
        full_turn = rotate_scenes(1, *full_turn)
    np.testing.assert_array_equal(full_turn[0], ds.tsdf)
    np.testing.assert_allclose(full_turn[3][..., :3], ds.grasps[..., :3], atol=1e-6)
    theta, x, contexts, index = ds.simulations(rotations=4)
    s, m = ds.success.shape
    assert theta.shape == (4 * s * m, 7) and contexts.shape[0] == 4 * s
    assert torch.equal(x[: s * m], x[s * m : 2 * s * m]) and int(index.max()) == 4 * s - 1
    with pytest.raises(ValueError, match="rotations"):
        ds.simulations(rotations=3)


# ------------------------------------------------------------------ runs that must not succeed


def test_a_folder_of_only_broken_objects_fails_before_anything_is_written(tmp_path):
    objects = tmp_path / "objects"
    objects.mkdir()
    (objects / "garbage.obj").write_text("v 0 0 zero\nf 1 2 3\n")
    (objects / "gone.urdf").write_text(
        '<robot name="r"><link name="l"><visual><geometry><mesh filename="gone.obj"/>'
        "</geometry></visual></link></robot>"
    )
    config = DatasetConfig(object_set=str(objects), num_scenes=2, grasps_per_scene=2)
    with pytest.raises(ObjectFileError, match=r"garbage\.obj"):
        generate_dataset(tmp_path / "data", config, show_progress=False)
    assert not (tmp_path / "data").exists()


def test_bad_options_are_refused_before_anything_is_written(tmp_path):
    with pytest.raises(ValueError, match="num_scenes"):
        DatasetConfig(num_scenes=0)
    with pytest.raises(ValueError, match="grasps_per_scene must be an int"):
        DatasetConfig(grasps_per_scene=2.5)
    with pytest.raises(ValueError, match="unknown object set 'kitchen'"):
        generate_dataset(tmp_path, DatasetConfig(object_set="kitchen"), show_progress=False)
    with pytest.raises(ValueError, match="unknown executor"):
        generate_dataset(tmp_path, CONFIG, show_progress=False, executor="slurm")
    with pytest.raises(ValueError, match="workers"):
        generate_dataset(tmp_path, CONFIG, show_progress=False, workers=0)
    assert list(tmp_path.iterdir()) == []


def _one_object_simulator(spec):
    return GraspSimulator(ObjectSet(spec.name.split("/")[0], 1, lambda i: spec))


def test_an_object_that_fails_stops_the_run_and_is_named(tmp_path):
    v, f = hull_mesh(box_points(0.04, 0.05, 0.06))
    good = make_spec("odd/box", v, f, "test")
    vertices = good.vertices.copy()
    vertices[0] = np.nan  # built by hand, past make_spec's checks: no place fits it
    spec = ObjectSpec("odd/nan-box", vertices, good.faces, True, "test")
    config = DatasetConfig(num_scenes=2, grasps_per_scene=2, scenes_per_shard=1)
    with _one_object_simulator(spec) as sim:
        with pytest.raises(GenerationError, match="odd/nan-box"):
            generate_dataset(tmp_path, config, show_progress=False, simulator=sim)
    assert not list(tmp_path.glob("shard-*"))  # not skipped as if the TSDF were empty
    assert json.loads((tmp_path / "dataset.json").read_text())["complete"] is False


def test_a_run_that_keeps_no_scene_is_an_error(tmp_path):
    v, f = hull_mesh(box_points(0.10, 0.10, 0.002))  # a plate the TSDF cannot tell from the table
    plate = make_spec("plates/plate", v, f, "test")
    config = DatasetConfig(num_scenes=2, grasps_per_scene=2, scenes_per_shard=1)
    with _one_object_simulator(plate) as sim:
        with pytest.raises(GenerationError, match="kept no scene.*2 scene seeds"):
            generate_dataset(tmp_path, config, show_progress=False, simulator=sim)
    summary = json.loads((tmp_path / "dataset.json").read_text())
    assert summary["complete"] is False
    assert len(list(tmp_path.glob("shard-*.npz"))) == 2  # the skipped seeds are recorded


_HOLD_LOCK = """
import sys, time
from simulators.grasping.data.lock import DatasetLock
DatasetLock(sys.argv[1]).acquire()
print("held", flush=True)
time.sleep(120)
"""


def test_a_second_generator_is_refused_and_a_dead_ones_lock_taken_over(tmp_path, sim):
    import subprocess
    import sys

    holder = subprocess.Popen(
        [sys.executable, "-c", _HOLD_LOCK, str(tmp_path)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(DatasetLockedError, match=f"process {holder.pid} .*generate.lock"):
            generate_dataset(tmp_path, CONFIG, show_progress=False, simulator=sim)
        assert not (tmp_path / "dataset.json").exists()
    finally:
        holder.kill()
        holder.wait()
    lock = tmp_path / "generate.lock"
    assert str(holder.pid) in lock.read_text()  # left behind by a process that is gone
    summary = generate_dataset(tmp_path, CONFIG, max_shards=1, show_progress=False, simulator=sim)
    assert summary["shards"] == 1 and not lock.exists()


def test_shards_stream_one_at_a_time(full):
    from simulators.grasping.data.shards import iter_shards, read_shard

    root, _ = full
    ds = GraspDataset(root)
    streamed = list(iter_shards(root))
    assert len(streamed) == 3
    np.testing.assert_array_equal(np.concatenate([s["grasps"] for s in streamed]), ds.grasps)
    assert "tsdf" not in streamed[0]  # the label shards alone: V stays in the cache
    small = read_shard(root / "shard-00000.npz", keys=("seeds", "reason"))
    assert set(small) == {"seeds", "reason"}
    with pytest.raises(ValueError, match="keys"):
        read_shard(root / "shard-00000.npz", keys=("tsdf",))


def test_generate_command_on_a_folder_in_millimetres(tmp_path, capsys):
    from simulators.grasping.cli import main

    objects = tmp_path / "objects"
    objects.mkdir()
    v, f = hull_mesh(box_points(40.0, 60.0, 50.0))  # millimetres
    meshes.write_obj(objects / "box_mm.obj", v, f)
    out = tmp_path / "data"
    args = ["generate", "--out", str(out), "--object-set", str(objects), "--scenes", "1"]
    args += ["--grasps", "2", "--workers", "1", "--quiet"]
    capsys.readouterr()
    with pytest.raises(SystemExit):
        main(args)
    err = capsys.readouterr().err
    assert re.search(r"box_mm\.obj.*millimetres read as metres.*scale=0\.001", err)
    with pytest.raises(ObjectFileError, match=r"box_mm\.obj"):
        main([*args, "--debug"])
    assert not out.exists()
    main([*args, "--object-scale", "0.001"])
    summary = json.loads(capsys.readouterr().out)
    assert summary["complete"] and summary["scenes"] == 1
    assert summary["config"]["object_scale"] == 0.001
    assert GraspDataset(out).objects[0].endswith("/box_mm")


def test_generate_checks_a_folder_against_the_datasets_hand(tmp_path, capsys):
    """An 8.5 cm cube fits the open Robotiq 3F (16.8 cm) but not the 8 cm parallel jaw."""
    from simulators.grasping.cli import main

    objects = tmp_path / "objects"
    objects.mkdir()
    v, f = hull_mesh(box_points(0.085, 0.085, 0.085))
    meshes.write_obj(objects / "cube.obj", v, f)
    args = ["generate", "--object-set", str(objects), "--scenes", "1", "--grasps", "2"]
    args += ["--workers", "1", "--quiet", "--debug"]
    out = tmp_path / "jaw"
    with pytest.raises(
        ObjectFileError, match=r"cube\.obj.*8\.5 x 8\.5 x 8\.5 cm.*open hand spans 8 cm"
    ):
        main([*args, "--out", str(out), "--hand", "parallel_jaw"])
    assert not out.exists()
    (cube,) = open_objects(dataclasses.replace(CONFIG, object_set=str(objects)))
    np.testing.assert_allclose(cube.extents, 0.085, atol=1e-9)


def test_the_first_scenes_alone_are_a_fixed_prefix_whatever_follows(tmp_path, full):
    root, _ = full
    whole = GraspDataset(root)
    n = len(whole)
    assert n >= 2, "the fixture keeps at least two scenes"
    first = GraspDataset(root, max_scenes=n - 1)
    assert len(first) == n - 1
    for key in ARRAYS:
        assert np.array_equal(getattr(first, key), getattr(whole, key)[: n - 1])
    # a later shard missing (a generation still running) does not change the prefix, but a
    # shard the prefix needs must be there
    part = tmp_path / "part"
    shutil.copytree(root, part)
    (part / "shard-00002.npz").unlink()
    counts = [len(data_module.read_shard(root / f"shard-{k:05d}.npz")["seeds"]) for k in range(2)]
    assert _same(
        GraspDataset(part, max_scenes=sum(counts)), GraspDataset(root, max_scenes=sum(counts))
    )
    with pytest.raises(ValueError, match="shard-00002.npz is missing"):
        GraspDataset(part, max_scenes=sum(counts) + 1, allow_incomplete=True)
    (part / "shard-00000.npz").unlink()
    with pytest.raises(ValueError, match="shard-00000.npz is missing"):
        GraspDataset(part, max_scenes=1, allow_incomplete=True)
    with pytest.raises(ValueError, match="max_scenes must lie in 1..3"):
        GraspDataset(root, max_scenes=4)


@pytest.fixture(scope="module")
def pairs(tmp_path_factory, sim):
    """``full``'s scenes in shards of two: the first shard can be cut."""
    root = tmp_path_factory.mktemp("pairs")
    generate_dataset(root, dataclasses.replace(CONFIG, scenes_per_shard=2), show_progress=False,
                     simulator=sim)  # fmt: skip
    return root


def test_the_scenes_from_a_first_one_on_skip_the_volumes_of_the_shards_before(tmp_path, pairs):
    whole = GraspDataset(pairs)
    c0 = len(data_module.read_shard(pairs / "shard-00000.npz")["seeds"])
    assert c0 == 2 and len(whole) == 3, "the fixture's scenes are none of them skipped"
    for first in (1, 2):  # the first shard cut, then left out
        later = GraspDataset(pairs, first_scene=first)
        assert len(later) == 3 - first
        for key in ARRAYS:
            assert np.array_equal(getattr(later, key), getattr(whole, key)[first:]), key
    assert np.array_equal(GraspDataset(pairs, first_scene=1, max_scenes=2).seeds, whole.seeds[1:2])
    # shard 0 lies wholly before scene 2: its volumes are neither needed nor rebuilt
    part = tmp_path / "part"
    shutil.copytree(pairs, part)
    volume_path(part, 0).unlink()
    assert _same(GraspDataset(part, first_scene=2, rebuild=False),
                 GraspDataset(pairs, first_scene=2))  # fmt: skip
    assert not volume_path(part, 0).exists()
    with pytest.raises(ValueError, match=r"no cached volumes for shards \[0\]"):
        GraspDataset(part, first_scene=1, rebuild=False)
    with pytest.raises(ValueError, match="leaves no scene below max_scenes = 2"):
        GraspDataset(pairs, first_scene=2, max_scenes=2)
    with pytest.raises(ValueError, match="from scene 3 on"):
        GraspDataset(pairs, first_scene=3)
    with pytest.raises(ValueError, match="first_scene must be an integer >= 0"):
        GraspDataset(pairs, first_scene=-1)


def test_shards_name_the_code_that_labelled_them(full, tmp_path):
    """Each shard carries the commit of the labelling code; the summary, the dataset card and
    the dataset read count scenes by it, and a shard from before the stamps reads as such."""
    from simulators.grasping.data.generate import summarize_dataset
    from simulators.grasping.data.provenance import UNRECORDED, code_version

    root, summary = full
    code = code_version()
    assert re.fullmatch(r"[0-9a-f]{12}(-dirty)?|sbi-manifold \S+", code), code
    paths = sorted(root.glob("shard-*.npz"))
    assert [data_module.read_shard_stamps(p).code for p in paths] == [code] * 3
    assert summary["codes"] == {code: summary["scenes"]}
    assert (
        f"labelled by code: {code} ({summary['scenes']} scenes)"
        in (root / "DATASET.md").read_text()
    )
    old = tmp_path / "old"
    shutil.copytree(root, old)
    scenes, skipped = _scenes(old, 0)
    trial = data_module.read_shard_stamps(paths[0]).trial
    data_module.write_shard(old / "shard-00000.npz", scenes, skipped, 6, trial)  # no stamp
    assert data_module.read_shard_stamps(old / "shard-00000.npz").code == UNRECORDED
    counts = summarize_dataset(old)["codes"]
    assert counts == {c: n for c, n in [(UNRECORDED, len(scenes)),
                                        (code, summary["scenes"] - len(scenes))] if n}  # fmt: skip
    assert GraspDataset(old, show_progress=False).codes == counts


def test_a_dataset_of_another_trial_version_is_refused(full, tmp_path, sim):
    import shutil

    from simulators.grasping.data.shards import read_shard_stamps
    from simulators.grasping.hand.version import UNVERSIONED, trial_version
    from simulators.grasping.model.training import TrainOptions, train_model

    root, _ = full
    assert GraspDataset(root).config.trial_version == trial_version()
    assert all(
        read_shard_stamps(p).trial == trial_version() for p in sorted(root.glob("shard-*.npz"))
    )
    # a shard labelled by another trial cannot join the dataset
    mixed = tmp_path / "mixed"
    shutil.copytree(root, mixed)
    scenes, skipped = _scenes(mixed, 1)
    data_module.write_shard(mixed / "shard-00001.npz", scenes, skipped, 6,
                            trial="robotiq_3f-000000000000")  # fmt: skip
    with pytest.raises(ValueError, match=r"shard-00001\.npz.*labelled by trial robotiq_3f-0000"):
        GraspDataset(mixed)
    # a whole dataset of another trial: read, but neither trained on nor extended by default
    other = tmp_path / "other"
    shutil.copytree(root, other)
    meta = json.loads((other / "dataset.json").read_text())
    meta["config"].pop("trial_version")  # a dataset written before versions
    (other / "dataset.json").write_text(json.dumps(meta))
    for k in range(3):
        scenes, skipped = _scenes(other, k)
        data_module.write_shard(other / f"shard-{k:05d}.npz", scenes, skipped, 6)  # no version
    assert GraspDataset(other).config.trial_version == UNVERSIONED
    options = TrainOptions(ensemble=1, epochs=1, scenes_per_batch=2)
    with pytest.raises(ValueError, match=r"labelled by trial unversioned.*--trial-version"):
        train_model(other, tmp_path / "m", options, show_progress=False, log=lambda *_: None)
    assert not (tmp_path / "m").exists()
    with pytest.raises(ValueError, match="different config"):
        generate_dataset(other, CONFIG, show_progress=False, simulator=sim)
    stale = dataclasses.replace(CONFIG, trial_version=UNVERSIONED)
    with pytest.raises(ValueError, match="mix two trials"):  # the simulator runs another trial
        generate_dataset(tmp_path / "stale", stale, show_progress=False, simulator=sim)


def test_a_dataset_grows_from_its_committed_files_on_another_machine(full, tmp_path, sim):
    """Generate two scenes, keep what a repository keeps (no volumes), extend to three in a
    fresh folder: the shards and the arrays of one run of three scenes."""
    root, _ = full
    first = tmp_path / "first"
    generate_dataset(first, dataclasses.replace(CONFIG, num_scenes=2), show_progress=False,
                     simulator=sim)  # fmt: skip
    card = (first / "DATASET.md").read_text()
    assert "--scenes 2" in card and CONFIG.trial_version in card
    clone = tmp_path / "clone"
    clone.mkdir()
    for path in [first / "dataset.json", first / "DATASET.md", *first.glob("shard-*.npz")]:
        shutil.copy(path, clone / path.name)
    summary = generate_dataset(clone, CONFIG, show_progress=False, simulator=sim)
    assert summary["complete"] and summary["shards"] == 3
    for k in range(3):
        name = f"shard-{k:05d}.npz"
        assert (clone / name).read_bytes() == (root / name).read_bytes()
    assert _same(GraspDataset(clone, show_progress=False), GraspDataset(root))
    assert "--scenes 3" in (clone / "DATASET.md").read_text()
    # a dataset whose last shard is partial cannot grow: that shard would change
    odd = dataclasses.replace(CONFIG, num_scenes=1, scenes_per_shard=2)
    generate_dataset(tmp_path / "odd", odd, show_progress=False, simulator=sim)
    with pytest.raises(ValueError, match="whole shards"):
        generate_dataset(tmp_path / "odd", dataclasses.replace(odd, num_scenes=4),
                         show_progress=False, simulator=sim)  # fmt: skip
    with pytest.raises(ValueError, match="only the number of scenes may grow"):
        generate_dataset(clone, dataclasses.replace(CONFIG, seed=8), show_progress=False,
                         simulator=sim)  # fmt: skip


def test_two_machines_write_disjoint_shard_ranges(full, tmp_path, sim):
    root, _ = full
    a, b = tmp_path / "a", tmp_path / "b"
    generate_dataset(a, CONFIG, shards=range(0, 2), show_progress=False, simulator=sim)
    generate_dataset(b, CONFIG, shards=range(2, 3), show_progress=False, simulator=sim)
    assert sorted(p.name for p in a.glob("shard-*")) == ["shard-00000.npz", "shard-00001.npz"]
    assert sorted(p.name for p in b.glob("shard-*")) == ["shard-00002.npz"]
    shutil.copy(b / "shard-00002.npz", a / "shard-00002.npz")  # what a merge of commits does
    assert _same(GraspDataset(a, show_progress=False), GraspDataset(root))
    with pytest.raises(ValueError, match="run past"):
        generate_dataset(a, CONFIG, shards=range(2, 5), show_progress=False, simulator=sim)
    from simulators.grasping.cli import main

    capsys_args = ["generate", "--out", str(a), "--scenes", "3", "--grasps", "6", "--seed", "7",
                   "--shard-size", "1", "--shards", "2-3", "--quiet"]  # fmt: skip
    with pytest.raises(SystemExit):
        main(capsys_args)


def test_the_committed_datasets_are_whole_and_of_one_trial():
    """Every dataset in the repository's datasets/ reads: its label shards are uncorrupted,
    labelled by its trial and hold a digest per scene (the volumes are not read here)."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "datasets"
    for folder in sorted(p for p in root.glob("*") if (p / "dataset.json").is_file()):
        config = data_module.read_config(folder)
        shards = sorted(folder.glob("shard-*.npz"))
        assert shards, folder
        for path in shards:
            labels = data_module.read_shard(path)
            assert data_module.read_shard_stamps(path).trial == config.trial_version, path
            assert labels["grasps"].shape[1:] == (config.grasps_per_scene, 7), path
            assert all(len(d) == 64 for d in labels["digests"]), path
            assert set(labels["seeds"] // 1_000_000) <= {config.seed}, path
        read_costs(folder)  # the cost records, where it has any, parse
