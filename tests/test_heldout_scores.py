"""The held-out figures of ``benchmarks/heldout_scores.py``: the within-scene AUC and its
paired comparison of two models on the same scenes."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent.parent / "benchmarks"))
from heldout_scores import (  # noqa: E402
    auc_by_reason,
    epochs_cell,
    paired_auc_difference,
    turned_scores,
)

from simulators.grasping.hand.trial import REASONS  # noqa: E402
from simulators.grasping.model.batches import SceneTensors, rotate_batch  # noqa: E402
from simulators.grasping.model.network import GraspNetworkConfig, GraspRatioNetwork  # noqa: E402
from simulators.grasping.model.ranking import scene_scores, within_scene_auc  # noqa: E402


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


def _random_scenes(num: int, grasps: int, res: int, seed: int) -> SceneTensors:
    g = torch.Generator().manual_seed(seed)
    centre = torch.zeros(num, 3)
    centre[:, :2] = (torch.rand(num, 2, generator=g) - 0.5) * 0.2
    half = 0.01 + 0.03 * torch.rand(num, 3, generator=g)
    centre[:, 2] = half[:, 2]
    yaw = torch.rand(num, 1, generator=g) * math.pi - math.pi / 2
    pos = centre[:, None] + half[:, None] * (2 * torch.rand(num, grasps, 3, generator=g) - 1)
    q = torch.randn(num, grasps, 4, generator=g)
    return SceneTensors(
        torch.rand(num, res, res, res, generator=g) * 2 - 1, torch.cat([centre, yaw], dim=1),
        centre - half, centre + half, torch.cat([pos, q / q.norm(dim=-1, keepdim=True)], -1),
        (torch.rand(num, grasps, generator=g) < 0.5).float(),
    )  # fmt: skip


def test_scores_averaged_over_the_four_turns_do_not_change_when_the_scene_is_turned():
    torch.manual_seed(0)
    config = GraspNetworkConfig(resolution=16, embedding_features=16, hidden_features=32)
    net = GraspRatioNetwork(config).eval()
    scenes = _random_scenes(5, 6, 16, seed=2)
    plain = scene_scores(net, scenes)
    averaged = turned_scores(net, scenes, plain)
    assert averaged.shape == plain.shape
    assert not torch.allclose(averaged, plain, atol=1e-3)  # an untrained network is not invariant
    # the four turns are an orbit: turning the scenes first permutes them
    turned = rotate_batch(scenes, torch.ones(len(scenes), dtype=torch.long))
    again = turned_scores(net, turned, scene_scores(net, turned))
    torch.testing.assert_close(again, averaged, atol=1e-4, rtol=0)


def test_the_kept_epoch_is_counted_from_one_as_the_model_card_counts_it():
    assert epochs_cell(78, 57) == "78 (58)"  # a record's best_epoch 57 is the 58th epoch of 78
    assert epochs_cell(1, 0) == "1 (1)"


def test_auc_by_reason_counts_the_pairs_of_each_failure_reason_alone():
    g = torch.Generator().manual_seed(1)
    reason = torch.randint(0, 4, (5, 12), generator=g)  # the floating hand's four reasons
    success = (reason == REASONS.index("success")).float()
    scores = torch.randn(5, 12, generator=g)
    out = auc_by_reason(scores, success, reason)
    assert list(out) == ["collision", "no_contact", "slipped"]  # the arm's reasons never occur
    for name, cell in out.items():
        # a failure of another reason is neither a success nor one of these failures: drop it
        keep = (success == 1) | (reason == REASONS.index(name))
        masked = torch.where(keep, scores, torch.nan)
        right = pairs = 0.0
        for s, y, k in zip(masked, success.bool(), keep, strict=True):
            pos, neg = s[y & k], s[~y & k]
            right += float((pos[:, None] > neg[None, :]).sum())
            pairs += len(pos) * len(neg)
        assert cell["auc"] == pytest.approx(right / pairs) and cell["pairs"] == pairs
    assert sum(c["share_of_failures"] for c in out.values()) == pytest.approx(1.0)
    # scores that order every success above the slipped failures give that reason an AUC of 1
    lifted = torch.where(success.bool(), scores + 100.0, scores)
    assert auc_by_reason(lifted, success, reason)["slipped"]["auc"] == 1.0
