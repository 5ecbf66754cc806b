"""``benchmarks/network_variants.py``: a variant is the default network and training options
with the changes asked for, and a model given by ``--trained`` is refused unless it records that
very network, those options and that many scenes (a comparison of unlike models would read as
an architecture's)."""

from __future__ import annotations

import json
import sys
from dataclasses import asdict
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent.parent / "benchmarks"))
from network_variants import check_trained, parse_trained, parse_variant  # noqa: E402

from simulators.grasping.model.network import GraspNetworkConfig  # noqa: E402
from simulators.grasping.model.options import TrainOptions  # noqa: E402

OPTIONS = TrainOptions(ensemble=1, epochs=120, learning_rate=3e-3, stop_after_epochs=20)


def test_a_variant_changes_only_what_it_names():
    default = GraspNetworkConfig.for_hand("robotiq_3f")
    changes = ["hidden_features=512", "channels=[8, 16, 32, 32]"]
    wide, options = parse_variant("robotiq_3f", "wide", changes, OPTIONS)
    assert wide.hidden_features == 512 and wide.channels == (8, 16, 32, 32)
    changed = {k for k, v in wide.to_dict().items() if v != default.to_dict()[k]}
    assert changed == {"hidden_features", "channels"} and options == OPTIONS
    assert parse_variant("robotiq_3f", "default", [], OPTIONS) == (default, OPTIONS)


def test_a_variant_can_change_the_training_and_keeps_the_rest():
    changes = ['negatives="expected"', "position_noise=0.002", "clip_max_norm=null", "seed=1"]
    config, options = parse_variant("robotiq_3f", "smooth", changes, OPTIONS)
    assert config == GraspNetworkConfig.for_hand("robotiq_3f")
    assert (options.negatives, options.position_noise) == ("expected", 0.002)
    assert options.clip_max_norm is None and options.seed == 1
    assert (options.epochs, options.learning_rate, options.ensemble) == (120, 3e-3, 1)


@pytest.mark.parametrize(
    "change, says",
    [
        ("hiden_features=512", "is not KEY=VALUE"),
        ("hidden_features", "is not KEY=VALUE"),
        ("hand=parallel_jaw", "is not KEY=VALUE"),  # the hand is the benchmark's, not a variant's
        ("ensemble=4", "is not KEY=VALUE"),  # one member per variant
        ('negatives="drawn"', "negatives must be"),
        ("position_noise=-1", "position_noise must be"),
        ("hidden_features=5l2", "is not a JSON value"),
        ("channels=[8, 16]", "channels and kernels"),
    ],
)
def test_a_bad_change_is_refused_by_name(change, says):
    with pytest.raises(SystemExit, match=says):
        parse_variant("robotiq_3f", "v", [change], OPTIONS)


def _trained(tmp_path: Path, config: GraspNetworkConfig, options: TrainOptions, scenes: int):
    record = {"options": asdict(options), "network": config.to_dict(), "data_scenes": scenes}
    (tmp_path / "train.json").write_text(json.dumps(record))
    return tmp_path


def test_a_trained_model_must_record_the_same_network_options_and_scenes(tmp_path):
    config = GraspNetworkConfig.for_hand("robotiq_3f")
    options = TrainOptions(ensemble=1, epochs=120, learning_rate=3e-3, stop_after_epochs=20)
    four = TrainOptions(ensemble=4, epochs=120, learning_rate=3e-3, stop_after_epochs=20)
    check_trained(_trained(tmp_path, config, four, 3000), config, options, 3000)  # ensemble aside
    with pytest.raises(SystemExit, match="another network"):
        wide, _ = parse_variant("robotiq_3f", "wide", ["hidden_features=512"], options)
        check_trained(_trained(tmp_path, config, options, 3000), wide, options, 3000)
    with pytest.raises(SystemExit, match=r"other options: \['epochs'\]"):
        short = TrainOptions(ensemble=1, epochs=60, learning_rate=3e-3, stop_after_epochs=20)
        check_trained(_trained(tmp_path, config, short, 3000), config, options, 3000)
    with pytest.raises(SystemExit, match="on 1200 scenes, not 3000"):
        check_trained(_trained(tmp_path, config, options, 1200), config, options, 3000)


def test_trained_folders_must_name_a_variant_and_hold_a_model(tmp_path):
    config = GraspNetworkConfig.for_hand("robotiq_3f")
    folder = _trained(tmp_path, config, TrainOptions(), 3000)
    variants = {"default": config}
    assert parse_trained([f"default={folder}"], variants) == {"default": folder}
    for item in (str(folder), f"wide={folder}", f"default={tmp_path / 'none'}"):
        with pytest.raises(SystemExit, match="--trained takes NAME=FOLDER"):
            parse_trained([item], variants)
