"""The grasp ratio network d_phi: shapes, context packing, sign invariance, prior box, learning."""

import json

import pytest
import torch

from sbi_manifold.inference import EnsembleRatioEstimator, ManifoldNRE
from simulators.grasping.context import context_dim, grasp_manifold, pack_context, unpack_context
from simulators.grasping.model.files import load_model, model_base_rate, save_model
from simulators.grasping.model.network import VOLUMES_HELD, GraspNetworkConfig, GraspRatioNetwork
from simulators.grasping.model.scene_memo import SceneFeatureMemo
from simulators.grasping.prior import ContextGraspPrior, PriorConfig, position_box

RES = 16  # a small grid keeps the tests fast; the default network uses 40
PAPER = PriorConfig(kind="paper")  # random grids show no room for a hand: the paper prior


def _contexts(num: int, generator: torch.Generator) -> torch.Tensor:
    """Random packed scenes: noise grids, boxes of a few cm somewhere on the table."""
    grids = torch.rand(num, RES, RES, RES, generator=generator) * 2 - 1
    centre = (torch.rand(num, 3, generator=generator) - 0.5) * torch.tensor([0.2, 0.2, 0.0])
    centre[:, 2] = 0.04
    half = 0.01 + 0.03 * torch.rand(num, 3, generator=generator)
    pose = torch.cat([centre, torch.rand(num, 1, generator=generator) - 0.5], dim=1)
    return pack_context(
        grids.numpy(), pose.numpy(), (centre - half).numpy(), (centre + half).numpy()
    )


@pytest.fixture
def net() -> GraspRatioNetwork:
    return GraspRatioNetwork(
        GraspNetworkConfig(resolution=RES, embedding_features=32, hidden_features=64)
    )


def test_pack_unpack_round_trip():
    g = torch.Generator().manual_seed(1)
    ctx = _contexts(3, g)
    assert ctx.shape == (3, context_dim(RES))
    grid, pose, low, high = unpack_context(ctx, RES)
    assert grid.shape == (3, RES, RES, RES) and pose.shape == (3, 4)
    assert torch.equal(pack_context(grid.numpy(), pose.numpy(), low.numpy(), high.numpy()), ctx)
    with pytest.raises(ValueError, match="object_pose"):
        pack_context(grid[0].numpy(), [0.0, 0.0, 0.0], low[0].numpy(), high[0].numpy())
    with pytest.raises(ValueError, match="last dimension"):
        unpack_context(ctx[:, :-1], RES)


def test_default_architecture_is_the_papers():
    net = GraspRatioNetwork()
    convs = [m for m in net.encoder.conv if isinstance(m, torch.nn.Conv3d)]
    assert [c.out_channels for c in convs] == [16, 32, 64, 64]
    assert [c.kernel_size[0] for c in convs] == [5, 3, 3, 3]
    assert all(c.stride == (2, 2, 2) for c in convs)
    hidden = [m for m in net.head if isinstance(m, torch.nn.Linear)]
    assert [m.out_features for m in hidden] == [256, 256, 2]  # one logit per outcome
    assert net.context_shape == (40**3 + 10,) and net.x_shape == (1,)


def test_shapes_and_grouped_embedding_agree(net):
    g = torch.Generator().manual_seed(2)
    ctx = _contexts(3, g)
    prior = ContextGraspPrior(PAPER, resolution=RES)
    h = prior(ctx).sample((5,)).permute(1, 0, 2).reshape(15, 7)  # 5 grasps per scene
    index = torch.arange(3).repeat_interleave(5)
    s = (torch.rand(15, 1, generator=g) < 0.5).float()
    direct = net(h, s, ctx[index])
    grouped = net.log_ratio_from_embedding(h, net.embed_grouped(s, ctx, index))
    assert direct.shape == (15,)
    torch.testing.assert_close(direct, grouped)
    # one scene embedded once against many grasps
    one = net(h[:5], torch.ones(1), ctx[0])
    assert one.shape == (5,)
    torch.testing.assert_close(one, net(h[:5], torch.ones(5, 1), ctx[0].expand(5, -1)))
    with pytest.raises(ValueError, match=r"context \(\*B, 4106\), got \(15, 1\) and \(15, 4105\)"):
        net(h, s, ctx[index, :-1])


def test_quaternion_sign_invariance(net):
    g = torch.Generator().manual_seed(3)
    ctx = _contexts(1, g)
    h = ContextGraspPrior(PAPER, resolution=RES)(ctx).sample((8,)).reshape(8, 7)
    flipped = torch.cat([h[:, :3], -h[:, 3:]], dim=1)
    torch.testing.assert_close(net(h, torch.ones(1), ctx[0]), net(flipped, torch.ones(1), ctx[0]))
    raw = GraspRatioNetwork(GraspNetworkConfig(resolution=RES, quaternion_features="raw"))
    assert not torch.allclose(raw(h, torch.ones(1), ctx[0]), raw(flipped, torch.ones(1), ctx[0]))


def test_position_box_matches_the_prior():
    g = torch.Generator().manual_seed(4)
    ctx = _contexts(4, g)
    prior = ContextGraspPrior(PAPER, resolution=RES)
    dist = prior(ctx)
    _, _, low, high = unpack_context(ctx, RES)
    centre, half = position_box(low, high, prior.config)
    x = dist.sample((200,))[..., :3]
    u = (x - centre) / half
    assert u.abs().max() <= 1.0 + 1e-5
    torch.testing.assert_close(u, dist.distributions[0].to_unit(x), atol=1e-5, rtol=1e-5)
    assert dist.batch_shape == (4,) and dist.event_shape == (7,)


def test_ranks_successful_grasps_above_failures_after_overfitting():
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(5)
    config = GraspNetworkConfig(resolution=RES, embedding_features=16, hidden_features=64)
    ctx = _contexts(6, g)
    prior = ContextGraspPrior(PAPER, resolution=RES)
    m = 64
    h = prior(ctx).sample((m,)).permute(1, 0, 2).reshape(-1, 7)
    index = torch.arange(6).repeat_interleave(m)
    _, _, low, high = unpack_context(ctx, RES)
    centre, _ = position_box(low, high, prior.config)
    # success: approach axis pointing down and the TCP above the box centre
    w, qx, qy, qz = h[:, 3:].unbind(-1)
    approach_z = 1 - 2 * (qx**2 + qy**2)
    success = (approach_z < -0.5) & (h[:, 2] > centre[index, 2])
    trainer = ManifoldNRE(prior, grasp_manifold(), estimator=GraspRatioNetwork(config))
    trainer.append_simulations(h, success[:, None].float(), ctx, context_index=index)
    est = trainer.train(
        max_epochs=60,
        batch_size=128,
        learning_rate=3e-3,
        stop_after_epochs=60,
        validation_fraction=0.17,
        seed=0,
    )
    with torch.no_grad():
        score = est.log_ratio_from_embedding(
            h, est.embed_grouped(torch.ones(len(h), 1), ctx, index)
        )
    pos, neg = score[success], score[~success]
    auc = (pos[:, None] > neg[None, :]).float().mean()
    assert auc > 0.85, f"AUC {auc:.3f}"


def test_save_and_load_model(tmp_path, net):
    g = torch.Generator().manual_seed(6)
    ctx = _contexts(1, g)
    h = ContextGraspPrior(PAPER, resolution=RES)(ctx).sample((4,)).reshape(4, 7)
    other = GraspRatioNetwork(net.config)
    ens = EnsembleRatioEstimator([net, other]).eval()
    save_model(ens, net.config, tmp_path / "m")
    loaded, config = load_model(tmp_path / "m")
    assert config == net.config and isinstance(loaded, EnsembleRatioEstimator)
    torch.testing.assert_close(loaded(h, torch.ones(1), ctx[0]), ens(h, torch.ones(1), ctx[0]))
    with pytest.raises(FileNotFoundError, match="model.json"):
        load_model(tmp_path / "missing")


def test_every_file_the_planner_reads_is_checked_and_named(tmp_path, net):
    from simulators.grasping import GraspPlanner

    root = save_model(net, net.config, tmp_path / "m", base_rate=0.4)
    assert model_base_rate(root) == 0.4
    assert GraspPlanner.load(root).base_rate == 0.4
    meta = json.loads((root / "model.json").read_text())
    # an edited prior setting (or base rate) would plan differently: refused, file named
    for edit in ({"config": {**meta["config"], "prior": {**meta["config"]["prior"],
                                                         "concentration": 4.0}}},
                 {"base_rate": 0.9}):  # fmt: skip
        (root / "model.json").write_text(json.dumps({**meta, **edit}))
        with pytest.raises(ValueError, match=r"model\.json.*edited"):
            GraspPlanner.load(root)
    (root / "model.json").write_text(json.dumps(meta))
    save_model(GraspRatioNetwork(net.config), net.config, tmp_path / "other")
    (root / "model.pt").write_bytes((tmp_path / "other" / "model.pt").read_bytes())
    with pytest.raises(ValueError, match="other weights"):
        load_model(root)
    (root / "model.json").write_text("{not json")
    with pytest.raises(ValueError, match=r"model\.json.*not valid JSON"):
        load_model(root)
    # a folder saved before model.json kept the base rate: train.json must say it
    legacy = save_model(net, net.config, tmp_path / "legacy")
    stored = json.loads((legacy / "model.json").read_text())
    (legacy / "model.json").write_text(json.dumps({k: stored[k] for k in ("config", "ensemble")}))
    load_model(legacy)  # the weights load
    with pytest.raises(FileNotFoundError, match=r"train\.json.*base rate"):
        GraspPlanner.load(legacy)
    (legacy / "train.json").write_text("{garbage")
    with pytest.raises(ValueError, match=r"train\.json.*not valid JSON"):
        GraspPlanner.load(legacy)
    (legacy / "train.json").write_text(json.dumps({"data_success_rate": 0.463}))
    assert GraspPlanner.load(legacy).base_rate == 0.463
    # a planner without a base rate plans, but gives no probability
    planner = GraspPlanner(net, net.config)
    with pytest.raises(ValueError, match="no base rate"):
        planner.success_probability(torch.zeros(1, 7), torch.zeros(1))


@pytest.mark.parametrize("outcome_input", [False, True])
def test_training_batch_of_outcomes_equals_each_outcome_alone(outcome_input):
    """The 1 + K outcomes of each grasp (training's layout) give, with shared hidden layers or
    with S as an input, the log r of each (grasp, outcome) pair computed on its own, values and
    weight gradients alike."""
    torch.manual_seed(7)
    g = torch.Generator().manual_seed(7)
    config = GraspNetworkConfig(
        resolution=RES, embedding_features=16, hidden_features=32, outcome_input=outcome_input
    )
    net = GraspRatioNetwork(config)
    ctx = _contexts(3, g)
    h = ContextGraspPrior(PAPER, resolution=RES)(ctx).sample((5,)).transpose(0, 1)  # (3, 5, 7)
    s = (torch.rand(3, 3, 5, 1, generator=g) < 0.5).float()  # (1 + K, U, M, 1), K = 2
    s[1] = 1 - s[0]  # both outcomes appear for every grasp
    rows = []
    hook = net.head[1].register_forward_hook(lambda m, i, o: rows.append(o.shape[:-1]))
    batch = net.log_ratio_from_embedding(h, net.embed(s, ctx[:, None]))
    hook.remove()
    assert rows == [(1, 3, 5) if not outcome_input else (3, 3, 5)]  # one pass per grasp
    batch.square().sum().backward()
    grads = [p.grad.clone() for p in net.parameters()]
    net.zero_grad()
    alone = torch.stack([
        torch.stack([
            torch.stack([net(h[u, m], s[k, u, m], ctx[u]) for m in range(5)]) for u in range(3)
        ]) for k in range(3)
    ])  # fmt: skip
    alone.square().sum().backward()
    torch.testing.assert_close(batch, alone)
    for got, want in zip(grads, (p.grad for p in net.parameters()), strict=True):
        torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-4)


def test_outcome_free_head_shares_its_hidden_layers_between_the_outcomes():
    config = GraspNetworkConfig(resolution=RES, embedding_features=16, hidden_features=32)
    assert not config.outcome_input
    net = GraspRatioNetwork(config)
    with_input = GraspRatioNetwork(GraspNetworkConfig(**{**config.__dict__, "outcome_input": True}))
    assert with_input.head[0].in_features == net.head[0].in_features + 1
    g = torch.Generator().manual_seed(8)
    ctx = _contexts(1, g)
    h = ContextGraspPrior(PAPER, resolution=RES)(ctx).sample((4,)).reshape(4, 7)
    # without the input, log r(S | h, V) is the S-th logit of one hidden vector: moving the
    # S = 0 output's weights leaves log r(S = 1) unchanged
    before = net(h, torch.ones(1), ctx[0])
    with torch.no_grad():
        net.head[-1].weight[0] += 1.0
    torch.testing.assert_close(net(h, torch.ones(1), ctx[0]), before)
    assert not torch.allclose(net(h, torch.zeros(1), ctx[0]), before)


def test_a_saved_configuration_without_the_field_keeps_the_outcome_input():
    values = GraspNetworkConfig().to_dict()
    del values["outcome_input"]
    assert GraspNetworkConfig.from_dict(values).outcome_input
    assert not GraspNetworkConfig.from_dict(GraspNetworkConfig().to_dict()).outcome_input


def test_remembered_scene_features_equal_fresh_ones_and_follow_v_and_the_weights(net):
    """Inference embeds of one V read the memo and give the log ratios of a fresh embedding
    (with gradients on, which never reads it), for S = 0 and 1; another V and weights changed
    in place are embedded afresh; and a remembered embedding still reads its volumes after the
    network has embedded more than ``VOLUMES_HELD`` other batches."""
    contexts = _contexts(VOLUMES_HELD + 2, torch.Generator().manual_seed(4))
    one, h = contexts[:1], torch.cat([torch.zeros(3, 3), torch.eye(4)[:3]], dim=1)

    def fresh(outcome: float) -> torch.Tensor:
        with torch.enable_grad():
            return net(h, torch.full((1,), outcome), one).detach()

    with torch.no_grad():
        first = net.embed(torch.ones(1), one)
        # a hit keeps the volume token (a miss takes a new one): equal bytes, another tensor
        assert torch.equal(net.embed(torch.ones(1), one.clone()), first)
        for outcome in (0.0, 1.0):
            assert torch.equal(net(h, torch.full((1,), outcome), one), fresh(outcome))
        assert not torch.equal(net.embed(torch.ones(1), contexts[1:2])[..., :-2], first[..., :-2])
        for i in range(VOLUMES_HELD + 1):  # batches of two scenes, never remembered
            net.embed(torch.ones(2, 1), contexts[i : i + 2])
        assert torch.equal(net.embed(torch.ones(1), one), first)
        assert torch.equal(net.log_ratio_from_embedding(h, first), fresh(1.0))  # volumes held
        weight = net.head[0].weight
        weight.add_(0.01)
        changed = net(h, torch.ones(1), one)
        assert torch.equal(changed, fresh(1.0)) and not torch.equal(
            changed, net.log_ratio_from_embedding(h, first)
        )
        weight.sub_(0.01)
    assert net.embed(torch.ones(1), one).requires_grad
    with pytest.raises(ValueError, match="size"):
        SceneFeatureMemo(size=0)
