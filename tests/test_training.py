"""Training of the grasp ensemble: batches (quarter turns, same-scene negatives), the loop, and
resuming from per-epoch checkpoints to the same weights as an uninterrupted run."""

import json

import numpy as np
import pytest
import torch

from simulators.grasping.data.dataset import rotate_scenes
from simulators.grasping.data.generate import generate_dataset
from simulators.grasping.data.shards import DatasetConfig
from simulators.grasping.model.batches import (
    SceneTensors,
    rotate_batch,
    scene_negatives,
    training_batch,
)
from simulators.grasping.model.files import load_model
from simulators.grasping.model.member import split_scenes
from simulators.grasping.model.network import GraspNetworkConfig, GraspRatioNetwork
from simulators.grasping.model.ranking import scene_scores, within_scene_auc
from simulators.grasping.model.steps import expected_negatives, with_views
from simulators.grasping.model.training import (
    TrainOptions,
    recorded_run,
    train_member,
    train_model,
)

RES = 16
SMALL = GraspNetworkConfig(resolution=RES, embedding_features=16, hidden_features=32)


def _scenes(num: int = 6, grasps: int = 8, seed: int = 0) -> SceneTensors:
    g = torch.Generator().manual_seed(seed)
    grid = torch.rand(num, RES, RES, RES, generator=g) * 2 - 1
    centre = (torch.rand(num, 3, generator=g) - 0.5) * torch.tensor([0.2, 0.2, 0.0])
    half = 0.01 + 0.03 * torch.rand(num, 3, generator=g)
    centre[:, 2] = half[:, 2]
    pose = torch.cat([centre, torch.rand(num, 1, generator=g) * np.pi - np.pi / 2], dim=1)
    pos = centre[:, None] + half[:, None] * (2 * torch.rand(num, grasps, 3, generator=g) - 1)
    q = torch.randn(num, grasps, 4, generator=g)
    h = torch.cat([pos, q / q.norm(dim=-1, keepdim=True)], dim=-1)
    success = (torch.rand(num, grasps, generator=g) < 0.3).float()
    return SceneTensors(grid, pose, centre - half, centre + half, h, success)


def test_rotate_batch_matches_rotate_scenes():
    s = _scenes(4)
    k = torch.tensor([0, 1, 2, 3])
    turned = rotate_batch(s, k)
    for j in range(4):
        grid, pose, bbox, grasps = rotate_scenes(
            int(k[j]), s.grid[j : j + 1].numpy(), s.pose[j : j + 1].numpy(),
            torch.stack([s.low, s.high], 1)[j : j + 1].numpy(), s.grasps[j : j + 1].numpy(),
        )  # fmt: skip
        assert torch.equal(turned.grid[j], torch.as_tensor(grid[0]))
        torch.testing.assert_close(turned.pose[j], torch.as_tensor(pose[0]), atol=1e-5, rtol=0)
        torch.testing.assert_close(turned.low[j], torch.as_tensor(bbox[0, 0]), atol=1e-6, rtol=0)
        torch.testing.assert_close(turned.high[j], torch.as_tensor(bbox[0, 1]), atol=1e-6, rtol=0)
        torch.testing.assert_close(turned.grasps[j], torch.as_tensor(grasps[0]), atol=1e-6, rtol=0)
    # the packed training batch holds the same turned scenes
    batch, contexts = training_batch(s, torch.arange(4), k)
    assert torch.equal(batch.grid, turned.grid)
    torch.testing.assert_close(batch.contexts(), contexts)
    torch.testing.assert_close(contexts, turned.contexts())


def test_scene_negatives_are_other_grasps_of_the_same_scene():
    s = _scenes(5, grasps=6)
    neg = scene_negatives(s.grasps, k=3, generator=torch.Generator().manual_seed(1))
    assert neg.shape == (3, 5, 6, 7)
    for j in range(5):
        rows = s.grasps[j]
        for k in range(3):
            # each negative is a grasp of scene j, never the positive itself, each used once
            match = (neg[k, j][:, None] == rows[None]).all(-1)
            assert match.sum(1).eq(1).all()
            partner = match.float().argmax(1)
            assert (partner != torch.arange(6)).all()
            assert sorted(partner.tolist()) == list(range(6))
        # the k shifts give different partners
        assert not torch.equal(neg[0, j], neg[1, j])
    with pytest.raises(ValueError, match="at least"):
        scene_negatives(s.grasps[:, :2], k=2)


def test_resumed_member_ends_where_an_uninterrupted_one_does(tmp_path):
    torch.set_num_threads(1)
    scenes = _scenes(8)
    options = TrainOptions(ensemble=1, epochs=3, scenes_per_batch=3, stop_after_epochs=10)
    full, full_history = train_member(scenes, options, SMALL, seed=4)
    folder = tmp_path / "member"
    part, history = train_member(scenes, options, SMALL, seed=4, folder=folder, epoch_budget=1)
    assert history["epochs"] == 1 and not history["done"]
    state = torch.load(folder / "checkpoint.pt", weights_only=True)
    assert set(state) == {"model", "best_model", "optimizer", "scheduler", "rng", "history"}
    for _ in range(2):
        part, history = train_member(scenes, options, SMALL, seed=4, folder=folder, epoch_budget=1)
    assert history["done"] and history["epochs"] == 3
    assert history["validation_loss"] == full_history["validation_loss"]
    assert history["train_loss"] == full_history["train_loss"]
    for key, value in full.state_dict().items():
        assert torch.equal(value, part.state_dict()[key]), key
    # a different seed trains a different network
    other, _ = train_member(scenes, options, SMALL, seed=5)
    assert not torch.equal(other.head[0].weight, full.head[0].weight)


def test_the_validation_auc_is_recorded_and_can_choose_the_epoch_kept():
    torch.set_num_threads(1)
    scenes = _scenes(20, grasps=8, seed=3)
    by_loss = TrainOptions(ensemble=1, epochs=5, scenes_per_batch=4, stop_after_epochs=10,
                           learning_rate=3e-3, validation_fraction=0.5)  # fmt: skip
    by_auc = TrainOptions(**{**by_loss.__dict__, "stop_on": "auc"})
    net_loss, h_loss = train_member(scenes, by_loss, SMALL, seed=2)
    net_auc, h_auc = train_member(scenes, by_auc, SMALL, seed=2)
    # the same steps: the choice of the figure changes only which epoch is kept
    assert h_loss["train_loss"] == h_auc["train_loss"]
    assert h_loss["validation_auc"] == h_auc["validation_auc"] and len(h_auc["validation_auc"]) == 5
    assert h_loss["best_epoch"] == int(np.argmin(h_loss["validation_loss"]))
    assert h_auc["best_epoch"] == int(np.argmax(h_auc["validation_auc"]))
    best = h_auc["best_epoch"]
    assert h_auc["best_validation_auc"] == max(h_auc["validation_auc"])
    assert h_auc["best_validation_loss"] == h_auc["validation_loss"][best]
    # the weights kept are that epoch's: their AUC on the validation scenes is the one recorded
    _, val_idx = split_scenes(len(scenes), 0.5, 2)
    val = scenes.take(val_idx)
    auc = within_scene_auc(scene_scores(net_auc, val), val.success)
    assert auc == pytest.approx(h_auc["best_validation_auc"], abs=1e-3)
    with pytest.raises(ValueError, match="stop_on"):
        TrainOptions(stop_on="accuracy")
    failures = _scenes(6)
    failures.success.zero_()
    with pytest.raises(ValueError, match="both outcomes"):
        train_member(failures, TrainOptions(ensemble=1, epochs=1, stop_on="auc"), SMALL, seed=0)


def test_a_record_made_before_an_option_existed_reads_with_its_default():
    options = TrainOptions(ensemble=2, epochs=3).__dict__
    old = {"options": {k: v for k, v in options.items() if k != "stop_on"}, "data_scenes": 4}
    assert recorded_run(old)["options"] == options and recorded_run(old)["data_scenes"] == 4
    with pytest.raises(ValueError, match="not TrainOptions'"):
        recorded_run({"options": {**options, "warmup": 3}})
    with pytest.raises(ValueError, match="learning_rate must be"):
        recorded_run({"options": {**options, "learning_rate": -1}})


def test_noise_and_validation_of_options():
    with pytest.raises(ValueError, match="loss"):
        TrainOptions(loss="bce")
    with pytest.raises(ValueError, match="validation_fraction"):
        TrainOptions(validation_fraction=1.0)
    noisy = TrainOptions(ensemble=1, epochs=1, position_noise=0.005, orientation_noise=0.1)
    net, history = train_member(_scenes(4), noisy, SMALL, seed=0)
    assert np.isfinite(history["train_loss"][0])


def test_an_epoch_budget_below_one_is_refused_before_anything_is_read_or_written(tmp_path):
    for budget in (0, -1):  # would train nothing and report "stopped; run again to resume"
        with pytest.raises(ValueError, match=f"epoch_budget must be >= 1.*got {budget}"):
            train_model(tmp_path / "no-data", tmp_path / "m", epoch_budget=budget)
    assert not (tmp_path / "m").exists()


def test_expected_negatives_weigh_each_grasps_other_trials():
    success = torch.tensor([[1.0, 0.0, 0.0, 1.0, 1.0], [0.0, 0.0, 0.0, 0.0, 1.0]])
    outcomes, weights = expected_negatives(success)
    assert outcomes.shape == (2, 2, 5, 1) and weights.shape == (2, 2, 5)
    assert torch.equal(outcomes[:, 0, 0, 0], torch.tensor([0.0, 1.0]))
    # grasp 0 of scene 0 succeeded: 2 of its 4 other trials did; grasp 1 failed: 3 of 4 did
    torch.testing.assert_close(weights[1, 0], torch.tensor([0.5, 0.75, 0.75, 0.5, 0.5]))
    torch.testing.assert_close(weights[1, 1], torch.tensor([0.25, 0.25, 0.25, 0.25, 0.0]))
    torch.testing.assert_close(weights.sum(0), torch.ones(2, 5))
    with pytest.raises(ValueError, match="at least 2 grasps"):
        expected_negatives(success[:, :1])
    with pytest.raises(ValueError, match="negatives"):
        TrainOptions(negatives="all")
    net, history = train_member(
        _scenes(4), TrainOptions(ensemble=1, epochs=1, negatives="expected"), SMALL, seed=0
    )
    assert np.isfinite(history["train_loss"][0]) and np.isfinite(history["validation_loss"][0])


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    generate_dataset(root, DatasetConfig(num_scenes=4, grasps_per_scene=8, scenes_per_shard=2),
                     show_progress=False)  # fmt: skip
    return root


def test_train_model_resumes_across_members(tiny_data, tmp_path):
    torch.set_num_threads(1)
    options = TrainOptions(ensemble=2, epochs=2, scenes_per_batch=2)
    train_model(tiny_data, tmp_path / "full", options, show_progress=False, log=lambda *_: None)
    out = tmp_path / "parts"
    for budget in (3, 1):  # member 0 done and member 1 one epoch in; then the last epoch
        done = train_model(tiny_data, out, options, epoch_budget=budget, show_progress=False,
                           log=lambda *_: None)  # fmt: skip
        assert (done is None) == (budget == 3)
    full, config = load_model(tmp_path / "full")
    part, _ = load_model(out)
    for key, value in full.state_dict().items():
        assert torch.equal(value, part.state_dict()[key]), key
    assert next(part.parameters()).device.type == "cpu"
    record = json.loads((out / "train.json").read_text())
    assert len(record["members"]) == 2 and record["data_scenes"] >= 1
    assert record["members"][1]["seed"] == 1 and record["hardware"]["device"] == "cpu"
    with pytest.raises(ValueError, match="other options"):
        train_model(tiny_data, out, TrainOptions(ensemble=3), show_progress=False)
    # members trained one per call (one per process or machine), then assembled
    split = tmp_path / "split"
    for members in ([1], [0], None):
        done = train_model(tiny_data, split, options, show_progress=False, log=lambda *_: None,
                           members=members)  # fmt: skip
        assert (done is None) == (members is not None)
    for key, value in full.state_dict().items():
        assert torch.equal(value, load_model(split)[0].state_dict()[key]), key
    with pytest.raises(ValueError, match="members"):
        train_model(tiny_data, split, options, show_progress=False, members=[2])


def test_hand_views_read_once_match_the_views_read_on_the_fly_and_survive_quarter_turns():
    torch.manual_seed(0)
    scenes = _scenes(5, 6)
    net = GraspRatioNetwork(SMALL)
    assert net.config.hand_view
    views = net.views(scenes.grid, scenes.grasps)
    assert views.shape == (5, 6, len(net.lattice))
    # turned together, grid and grasps give the same view: the turns keep the views as they are
    turned = rotate_batch(scenes, torch.tensor([1, 2, 3, 0, 1]))
    torch.testing.assert_close(net.views(turned.grid, turned.grasps), views, atol=1e-5, rtol=0)
    contexts = turned.contexts()
    outcome = torch.stack([turned.success, 1 - turned.success])[..., None]
    emb = net.embed(outcome, contexts[:, None])
    torch.testing.assert_close(
        net.log_ratio_from_embedding(turned.grasps, emb, views=views),
        net.log_ratio_from_embedding(turned.grasps, emb),
        atol=1e-5,
        rtol=1e-5,
    )
    with pytest.raises(ValueError, match="views must have shape"):
        net.log_ratio_from_embedding(turned.grasps, emb, views=views[..., :-1])
    # training reads them once, and not where noise moves the grasps at every step
    options = TrainOptions(ensemble=1, epochs=1)
    assert with_views(scenes, net, options, "cpu").views is not None
    noisy = TrainOptions(ensemble=1, epochs=1, position_noise=0.001)
    assert with_views(scenes, net, noisy, "cpu").views is None
    paper = GraspRatioNetwork(GraspNetworkConfig(resolution=RES, hand_view=None))
    assert with_views(scenes, paper, options, "cpu").views is None
    with pytest.raises(ValueError, match="no hand view"):
        paper.views(scenes.grid, scenes.grasps)
    paper_emb = paper.embed(outcome, contexts[:, None])
    with pytest.raises(ValueError, match="without a hand view"):
        paper.log_ratio_from_embedding(turned.grasps, paper_emb, views=views)
