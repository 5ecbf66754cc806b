"""GraspPlanner: every method returns a grasp on the prior's support, the MAP never loses to its
start, planning from a TSDF equals planning from the scene, member scores, the geometric
baseline."""

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from sbi_manifold.inference import EnsembleRatioEstimator
from sbi_manifold.rotations import quaternion_multiply, quaternion_to_matrix
from simulators.grasping import GraspPlanner, GraspSimulator
from simulators.grasping.baselines import geometric_grasp
from simulators.grasping.context import scene_context
from simulators.grasping.model.files import pretrained_model_path
from simulators.grasping.model.network import GraspNetworkConfig, GraspRatioNetwork
from simulators.grasping.model.scores import ScoredEnsemble
from simulators.grasping.planning import PAPER_PROTOCOL, PlanConfig

FAST = replace(PAPER_PROTOCOL, num_init_samples=64, num_iter=15)


@pytest.fixture(scope="module")
def scene():
    with GraspSimulator("test") as sim:
        return sim.sample_scene(1003)


@pytest.fixture(scope="module")
def planner():
    torch.manual_seed(0)
    config = GraspNetworkConfig()
    members = [GraspRatioNetwork(config) for _ in range(2)]
    return GraspPlanner(EnsembleRatioEstimator(members).eval(), config, FAST, base_rate=0.1)


def test_every_method_returns_a_grasp_in_the_prior_support(planner, scene):
    context = scene_context(scene)
    prior = planner.prior(context[None])
    for method in ("map", "mle", "best_of_prior", "prior"):
        h, log_r = planner.plan(scene, method)
        assert h.shape == (7,) and h.dtype == np.float64
        assert abs(np.linalg.norm(h[3:]) - 1) < 1e-9
        assert np.all(h[:3] >= scene.bbox[0] - 1e-5) and np.all(h[:3] <= scene.bbox[1] + 1e-5)
        assert bool(prior.feasible(torch.as_tensor(h, dtype=torch.float32)[None])[0]), method
        assert log_r == pytest.approx(float(planner.log_ratio(h, context)), abs=1e-5)
        assert 0.0 <= float(planner.success_probability(h, context)) <= 1.0
    with pytest.raises(ValueError, match="method"):
        planner.plan(scene, "random")


def test_map_never_scores_below_its_start_and_ranked_draw_is_the_best(planner, scene):
    context = scene_context(scene)
    draws = planner._draws(context, scene.seed)
    post = planner.posterior(prior="map")
    start = post.log_prob(draws, torch.ones(1), context).max()
    h_map, _ = planner.plan(scene, "map")
    assert planner._objective(torch.as_tensor(h_map), context, "map") >= float(start) - 1e-5
    h_best, log_r = planner.plan(scene, "best_of_prior")
    scores = planner.log_ratio(draws.numpy(), context)
    assert log_r == pytest.approx(float(scores.max()), abs=1e-5)
    # keep_best_draw: the MAP's log r is never below the ranked draw's; start="ratio" starts
    # the ascent there
    for start in ("posterior", "ratio"):
        keep = PlanConfig(num_init_samples=64, num_iter=15, keep_best_draw=True, start=start)
        strict = GraspPlanner(planner.estimator, planner.network_config, keep)
        planned = strict.plan(scene, "map")
        assert planned.log_r >= log_r - 1e-5
    with pytest.raises(ValueError, match="start"):
        PlanConfig(start="best")
    assert PlanConfig().keep_best_draw and PlanConfig().start == "ratio"
    assert PAPER_PROTOCOL.num_iter == 300 and PAPER_PROTOCOL.start == "posterior"


def test_plan_from_tsdf_equals_plan_from_the_scene(planner, scene):
    a = planner.plan(scene, "best_of_prior", seed=5)
    b = planner.plan_from_tsdf(scene.tsdf, "best_of_prior", seed=5)
    np.testing.assert_allclose(a.h, b.h, atol=1e-6)
    with pytest.raises(ValueError, match="40"):
        planner.plan_from_tsdf(np.ones((20, 20, 20), dtype=np.float32))
    with pytest.raises(ValueError, match="cube"):
        planner.plan_from_tsdf(scene.tsdf, origin=(-0.2, -0.15, 0.0))


def test_member_scores_are_ordered(planner, scene):
    context = scene_context(scene)
    h = planner._draws(context, 1)[:20]
    emb = planner.estimator.embed(torch.ones(1), context[None])
    values = {
        s: ScoredEnsemble(planner.estimator, s).log_ratio_from_embedding(h, emb).detach()
        for s in ("ensemble", "mean", "min")
    }
    assert torch.all(values["min"] <= values["mean"] + 1e-6)
    assert torch.all(values["mean"] <= values["ensemble"] + 1e-6)  # Jensen
    with pytest.raises(ValueError, match="score"):
        PlanConfig(score="max")


def test_smoothed_score_is_the_average_over_its_fixed_hand_perturbations(planner, scene):
    context = scene_context(scene)
    h = planner._draws(context, 2)[:5]
    emb = planner.estimator.embed(torch.ones(1), context[None])
    plain = ScoredEnsemble(planner.estimator, "mean")
    smooth = ScoredEnsemble(planner.estimator, "mean", smoothing=(0.004, 0.06), samples=3)
    shift, turn = smooth.offsets
    moved = [
        torch.cat([h[:, :3] + shift[i], quaternion_multiply(h[:, 3:], turn[i].expand(5, 4))], -1)
        for i in range(3)
    ]
    manual = torch.stack([plain.log_ratio_from_embedding(m, emb) for m in moved]).mean(0)
    torch.testing.assert_close(smooth.log_ratio_from_embedding(h, emb), manual)
    assert torch.allclose(turn.norm(dim=-1), torch.ones(3)) and shift.abs().max() < 0.03
    zero = ScoredEnsemble(planner.estimator, "mean", smoothing=(0.0, 0.0))
    assert torch.equal(
        zero.log_ratio_from_embedding(h, emb), plain.log_ratio_from_embedding(h, emb)
    )
    smoothed = GraspPlanner(planner.estimator, planner.network_config,
                            PlanConfig(num_init_samples=64, num_iter=15, start="ratio",
                                       keep_best_draw=True, smoothing=(0.003, 0.05)))  # fmt: skip
    h_map, _ = smoothed.plan(scene, "map", seed=4)
    h_best, _ = smoothed.plan(scene, "best_of_prior", seed=4)
    assert smoothed._score(h_map, context) >= smoothed._score(h_best, context) - 1e-6
    with pytest.raises(ValueError, match="smoothing"):
        PlanConfig(smoothing=(-0.1, 0.0))


def test_ascent_margin_keeps_the_ascent_clear_or_leaves_the_draw(planner, scene):
    context = scene_context(scene)
    prior = planner.prior(context[None])
    draws = planner._draws(context, 3)
    strict = prior.with_margin(0.012).feasible(draws)
    assert (strict <= prior.feasible(draws)).all() and strict.sum() < prior.feasible(draws).sum()
    cfg = PlanConfig(num_init_samples=64, num_iter=15)
    for margin in (0.008, 0.045):
        margined = GraspPlanner(planner.estimator, planner.network_config,
                                replace(cfg, ascent_margin=margin))  # fmt: skip
        h_map, _ = margined.plan(scene, "map", seed=3)
        h_best, _ = margined.plan(scene, "best_of_prior", seed=3)
        moved = not np.allclose(h_map, h_best)
        clear = bool(prior.with_margin(margin).feasible(torch.as_tensor(h_map[None]).float())[0])
        assert clear or not moved  # a moved grasp keeps the margin's clearance
    assert not moved  # no grasp clears 4.5 cm around the hand: the ranked draw is returned
    with pytest.raises(ValueError, match="ascent_margin"):
        PlanConfig(ascent_margin=0.2)


def test_geometric_grasp_is_top_down_across_the_principal_axis(scene):
    h = geometric_grasp(scene.volume)
    rot = quaternion_to_matrix(h[3:])
    np.testing.assert_allclose(rot[:, 2], [0, 0, -1], atol=1e-9)  # approach straight down
    yaw = float(scene.volume.object_pose()[3])
    major = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    assert abs(rot[:, 0] @ major) < 1e-9  # fingers close across the principal axis
    np.testing.assert_allclose(h[:2], scene.volume.object_pose()[:2], atol=1e-6)
    top = scene.volume.object_points()[:, 2].max()
    assert h[2] == pytest.approx(max(top - 0.03, 0.01))


def test_pretrained_loads_the_shipped_model_or_says_how_to_train():
    if (pretrained_model_path() / "model.json").is_file():
        planner = GraspPlanner.pretrained()
        assert next(planner.estimator.parameters()).device.type == "cpu"
        assert len(planner.estimator) == 4
    else:
        with pytest.raises(FileNotFoundError, match="sbi-grasp train"):
            GraspPlanner.pretrained()


def test_remembered_draws_equal_fresh_ones_and_leave_the_same_random_state(planner, scene):
    prior = planner.posterior().prior_at(scene_context(scene))
    states, draws = [], []
    for _ in range(2):  # the second call is served from the cache
        torch.manual_seed(11)
        draws.append(prior.sample((50,)))
        states.append(torch.get_rng_state())
        after = torch.rand(3)
    assert torch.equal(draws[0], draws[1]) and torch.equal(states[0], states[1])
    fresh = planner.prior(scene_context(scene)[None])
    torch.manual_seed(11)
    assert torch.equal(fresh.sample((50,)).reshape(50, 7), draws[0].reshape(50, 7))
    assert torch.equal(torch.rand(3), after)


def test_a_feasibility_check_picks_the_best_passing_draw_and_vetoes_the_ascent(planner, scene):
    """``feasible``: the best-ranked draw that passes; an ascended grasp that fails it gives way
    to that draw; with no draw passing, the best-ranked one (checks at most 20 draws)."""
    context = scene_context(scene)
    draws = planner._draws(context, scene.seed).double().numpy()
    scores = planner.log_ratio(draws, context).numpy()
    order = np.argsort(-scores, kind="stable")
    banned = {tuple(np.round(draws[i], 5)) for i in order[:3]}  # the three best are "unreachable"
    checked = []

    def feasible(h):
        checked.append(h)
        return tuple(np.round(h, 5)) not in banned

    h, _ = planner.plan(scene, "best_of_prior", feasible=feasible)
    best = draws[order[3]]
    np.testing.assert_allclose(h, [*best[:3], *(best[3:] / np.linalg.norm(best[3:]))], atol=1e-6)
    assert len(checked) == 4
    for method in ("map", "mle"):
        planned, _ = planner.plan(scene, method, feasible=feasible)
        assert tuple(np.round(planned, 5)) not in banned
        veto, _ = planner.plan(
            scene, method, feasible=lambda g: tuple(np.round(g, 5)) == tuple(np.round(h, 5))
        )
        np.testing.assert_allclose(veto, h, atol=1e-6)  # the ascent's result failed: the draw
    checked.clear()
    h, _ = planner.plan(scene, "best_of_prior", feasible=lambda g: checked.append(g) or False)
    assert len(checked) == 20
    np.testing.assert_allclose(h[:3], draws[order[0], :3], atol=1e-6)


def test_the_stopped_ascent_is_a_prefix_of_the_full_one(planner, scene):
    """The default's stopping rule only cuts the steps short: where it ends, the full ascent
    was at the same point, and the paper's protocol runs every step."""
    histories = {}
    for name, tolerance in (("full", None), ("stopped", 1e-3)):
        config = PlanConfig(num_init_samples=64, num_iter=60, stop_tolerance=tolerance,
                            stop_patience=5)  # fmt: skip
        run = GraspPlanner(planner.estimator, planner.network_config, config)
        ascend = run._ascend
        run._ascend = lambda *a, _f=ascend, _n=name: histories.setdefault(_n, _f(*a))
        run.plan(scene, "map")
    full, stopped = histories["full"].history, histories["stopped"].history
    assert len(full) == 61 and len(stopped) < 61
    torch.testing.assert_close(stopped, full[: len(stopped)])
    assert float(stopped[-1] - stopped[-6]) <= 1e-3
    assert PAPER_PROTOCOL.stop is None and PlanConfig().stop.tolerance == 1e-4
    with pytest.raises(ValueError, match="stop_tolerance"):
        PlanConfig(stop_tolerance=-1.0)
