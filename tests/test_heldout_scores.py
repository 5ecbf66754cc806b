"""The held-out figures of ``benchmarks/heldout_scores.py``: the within-scene AUC and its
paired comparison of two models on the same scenes."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent.parent / "benchmarks"))
from heldout_scores import paired_auc_difference  # noqa: E402

from simulators.grasping.model.ranking import within_scene_auc  # noqa: E402


def _brute_force_auc(scores: torch.Tensor, success: torch.Tensor) -> float:
    right = pairs = 0.0
    for s, y in zip(scores.tolist(), success.bool().tolist(), strict=True):
        for i in range(len(s)):
            for j in range(len(s)):
                if y[i] and not y[j]:
                    pairs += 1
                    right += 1.0 if s[i] > s[j] else 0.5 if s[i] == s[j] else 0.0
    return right / pairs


def test_within_scene_auc_pools_the_pairs_of_every_scene():
    g = torch.Generator().manual_seed(0)
    success = torch.rand(6, 9, generator=g) < 0.5
    success[0] = True  # a scene with one outcome only has no pairs
    scores = torch.randint(0, 4, (6, 9), generator=g).float()  # ties count one half
    assert within_scene_auc(scores, success) == pytest.approx(_brute_force_auc(scores, success))


def test_paired_difference_finds_the_better_model_and_is_zero_against_itself():
    g = torch.Generator().manual_seed(1)
    success = torch.rand(60, 32, generator=g) < 0.5
    noise = torch.randn(60, 32, generator=g)
    weak, strong = success + 2.0 * noise, success + 0.5 * noise
    same = paired_auc_difference(weak, weak, success, draws=500)
    assert same["difference"] == 0.0 and same["ci"] == [0.0, 0.0]
    assert same["scenes_better"] == same["scenes_worse"] == 0
    better = paired_auc_difference(weak, strong, success, draws=500)
    expected = within_scene_auc(strong, success) - within_scene_auc(weak, success)
    assert better["difference"] == pytest.approx(expected)
    assert 0.0 < better["ci"][0] < better["difference"] < better["ci"][1]
    assert better["scenes_better"] > better["scenes_worse"]
    assert better["scenes_with_pairs"] == 60
    assert paired_auc_difference(weak, strong, success, draws=500) == better  # seeded


def test_within_scene_auc_refuses_unlike_shapes_and_is_nan_without_pairs():
    with pytest.raises(ValueError, match=r"must both be \(U, M\)"):
        within_scene_auc(torch.zeros(3, 4), torch.zeros(3, 5))
    one_outcome = torch.ones(2, 4, dtype=torch.bool)
    assert math.isnan(within_scene_auc(torch.randn(2, 4), one_outcome))
