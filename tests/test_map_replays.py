"""The replays of ``benchmarks/map_replays.py``: the move of a grasp, its seeding, and the
split of a model's failures by the replays' success."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent.parent / "benchmarks"))
from map_replays import (  # noqa: E402
    grasp_stats,
    nudged,
    paired_local_difference,
    plan_lines,
    replay_grasps,
)


def test_nudged_moves_the_position_and_turns_the_orientation_by_eps():
    q = np.array([0.3, -0.5, 0.6, 0.1])
    h = [0.1, -0.2, 0.05, *(q / np.linalg.norm(q))]
    for eps in (1e-6, 1e-4, 0.05):
        out = np.asarray(nudged(h, eps, np.random.default_rng(3)))
        assert np.linalg.norm(out[:3] - h[:3]) == pytest.approx(eps, rel=1e-9)
        assert np.linalg.norm(out[3:]) == pytest.approx(1.0, abs=1e-12)
        angle = 2 * np.arccos(min(1.0, abs(float(out[3:] @ np.asarray(h[3:])))))
        assert angle == pytest.approx(eps, rel=1e-4, abs=1e-7)


def test_replays_depend_on_the_scene_and_the_index_alone():
    h = [0.0, 0.0, 0.1, 1.0, 0.0, 0.0, 0.0]
    six = replay_grasps(h, 17, 1e-3, 6)
    assert replay_grasps(h, 17, 1e-3, 4) == six[:4]  # more replays extend, never reshuffle
    assert replay_grasps(h, 18, 1e-3, 6) != six
    assert len({tuple(r) for r in six}) == 6


def test_grasp_stats_splits_failures_by_their_replays():
    recorded = np.array([True, True, False, False, False, True])
    local = np.array([1.0, 1 / 3, 2 / 3, 0.0, 1 / 6, 0.5])
    s = grasp_stats(recorded, local)
    assert s["recorded"] == pytest.approx(0.5)
    assert s["local"] == pytest.approx(local.mean())
    assert (s["failures"], s["failures_mostly_succeed"], s["failures_always_fail"]) == (3, 1, 1)
    assert s["successes_mostly_fail"] == 1
    assert s["failures_local"] == pytest.approx((2 / 3 + 0 + 1 / 6) / 3)
    assert s["mixed"] == pytest.approx(4 / 6)
    # the expected failure 1 - mean(p-hat) is the firm part plus the mixed part
    assert s["loss_firm"] == pytest.approx(1 / 6)
    assert s["loss_firm"] + s["loss_mixed"] == pytest.approx(1 - local.mean())


def test_paired_local_difference_is_zero_against_itself_and_finds_the_better():
    rng = np.random.default_rng(0)
    a = rng.uniform(size=200)
    same = paired_local_difference(a, a, draws=300)
    assert same["difference"] == 0.0 and same["ci"] == (0.0, 0.0)
    better = paired_local_difference(np.clip(a + 0.1, 0, 1), a, draws=300)
    assert better["ci"][0] > 0 and better["b_higher"] == 0
    assert paired_local_difference(a[::-1], a, seed=5) == paired_local_difference(
        a[::-1], a, seed=5
    )


def test_plan_lines_name_the_options_that_differ_and_only_those():
    plan = {"num_iter": 100, "smoothing": [0.0, 0.0], "optimizer": "sgd"}
    assert plan_lines(plan, dict(plan), ["a", "b"]) == []
    (_, line) = plan_lines(plan, {**plan, "smoothing": [0.003, 0.05]}, ["plain", "smoothed"])
    assert "`smoothing`: [0.0, 0.0] (plain), [0.003, 0.05] (smoothed)" in line
    assert "num_iter" not in line and "optimizer" not in line
