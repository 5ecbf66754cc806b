"""Executors of the data generation: in-process, a local process pool and Ray give the same shard
files byte for byte; a generator killed mid-run resumes to those same files."""

import os
import signal
import subprocess
import sys
import time

import pytest

from simulators.grasping.data.generate import generate_dataset
from simulators.grasping.data.shards import DatasetConfig, shard_path

CONFIG = DatasetConfig(num_scenes=2, grasps_per_scene=2, scenes_per_shard=1, seed=3)


def _shards(root, config=CONFIG) -> list[bytes]:
    return [shard_path(root, k).read_bytes() for k in range(config.num_shards)]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    root = tmp_path_factory.mktemp("in_process")
    generate_dataset(root, CONFIG, show_progress=False, workers=1)
    return _shards(root)


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "simulators.grasping.cli", "generate", "--quiet", *args]


def _options(root, config=CONFIG) -> list[str]:
    return [
        "--out",
        str(root),
        "--scenes",
        str(config.num_scenes),
        "--grasps",
        str(config.grasps_per_scene),
        "--shard-size",
        str(config.scenes_per_shard),
        "--seed",
        str(config.seed),
    ]


def test_a_process_pool_writes_the_same_bytes(tmp_path, reference):
    summary = generate_dataset(tmp_path, CONFIG, show_progress=False, workers=2)
    assert summary["complete"] and _shards(tmp_path) == reference


def test_ray_on_a_local_instance_writes_the_same_bytes(tmp_path, reference):
    import ray

    context = ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        address = context.address_info["gcs_address"]
        # a second driver, the command line, joins the instance as it would join a cluster
        run = subprocess.run(
            _cli(*_options(tmp_path), "--executor", "ray", "--address", address),
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert run.returncode == 0, run.stderr[-3000:]
    finally:
        ray.shutdown()
    assert '"complete": true' in run.stdout
    assert _shards(tmp_path) == reference


def test_a_killed_generator_resumes_to_the_same_bytes(tmp_path):
    config = DatasetConfig(num_scenes=3, grasps_per_scene=2, scenes_per_shard=1, seed=4)
    whole = tmp_path / "whole"
    generate_dataset(whole, config, show_progress=False, workers=1)
    part = tmp_path / "part"
    run = subprocess.Popen(_cli(*_options(part, config), "--workers", "1"), start_new_session=True)
    try:
        deadline = time.time() + 120
        while not shard_path(part, 0).exists() and time.time() < deadline:
            time.sleep(0.05)
        os.killpg(run.pid, signal.SIGKILL)  # no clean-up of any kind
    finally:
        run.wait()
    assert shard_path(part, 0).exists() and not shard_path(part, 2).exists()
    assert (part / "generate.lock").exists()  # stale: its process is gone
    summary = generate_dataset(part, config, show_progress=False, workers=1)
    assert summary["complete"] and _shards(part, config) == _shards(whole, config)
    assert not list(part.glob("*.tmp")) and not (part / "generate.lock").exists()
