"""``benchmarks/scene_cost.py``: it reruns a dataset's committed scenes as the generator ran
them, and its checks of the reproduced volume and labels can fail."""

import sys
from pathlib import Path

import numpy as np
import pytest

from simulators.grasping.data import executors
from simulators.grasping.data.generate import generate_dataset
from simulators.grasping.data.shards import DatasetConfig, read_shard, scene_seed
from simulators.grasping.hand.version import trial_version

sys.path.insert(0, str(Path(__file__).parent.parent / "benchmarks"))
from scene_cost import committed_scenes, profile_scene  # noqa: E402

CONFIG = DatasetConfig(
    num_scenes=3,
    grasps_per_scene=4,
    scenes_per_shard=2,
    seed=5,
    trial_version=trial_version(hand="parallel_jaw"),
)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("scene_cost")
    generate_dataset(root, CONFIG, show_progress=False)
    return root


def test_committed_scenes_are_read_in_order_from_the_index_asked(dataset):
    seeds = np.concatenate(
        [read_shard(dataset / f"shard-{k:05d}.npz", keys=("seeds",))["seeds"] for k in range(2)]
    )
    assert [c["seed"] for c in committed_scenes(dataset, 0, len(seeds))] == seeds.tolist()
    later = [s for s in seeds.tolist() if s >= scene_seed(CONFIG.seed, 1)]
    assert [c["seed"] for c in committed_scenes(dataset, 1, len(later))] == later
    with pytest.raises(ValueError, match="fewer than"):
        committed_scenes(dataset, 0, len(seeds) + 1)


def test_a_committed_scene_reproduces_and_a_changed_label_is_seen(dataset):
    sim = executors.simulator_for(CONFIG)
    committed = committed_scenes(dataset, 0, 1)[0]
    row = profile_scene(sim, committed)
    assert row["same_volume"] and row["same_grasps"]
    assert row["same_labels"] == CONFIG.grasps_per_scene
    assert row["steps_per_grasp"] > 0 and 0 < row["step_share_of_trials"] <= 1
    changed = dict(committed, success=~committed["success"], digest="0" * 64)
    row = profile_scene(sim, changed)
    assert not row["same_volume"] and row["same_labels"] == 0
