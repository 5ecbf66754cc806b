"""The default grasp prior: the paper's prior truncated to the grasps that V does not rule out."""

import numpy as np
import pytest
import torch

from sbi_manifold.rotations import quaternion_to_matrix
from simulators.grasping import GraspSimulator
from simulators.grasping.context import pack_context
from simulators.grasping.hand.clearance import clear_of_points, open_hand_boxes, swept_hand
from simulators.grasping.hand.frames import top_down_quaternion
from simulators.grasping.hand.hands import as_hand
from simulators.grasping.perception.tsdf import TSDFVolume
from simulators.grasping.prior import ContextGraspPrior, PriorConfig, grasp_prior, scene_prior
from simulators.grasping.prior.feasible import (
    ClearanceConfig,
    FeasibleGraspPrior,
    NoFeasibleGraspError,
)


def _box_tsdf(n: int = 40, size: float = 0.30) -> np.ndarray:
    """Analytic truncated SDF of a box [-3, 3] x [-2, 2] x [0, 5] cm on the table."""
    centres = -size / 2 + (np.arange(n) + 0.5) * size / n
    x, y, z = np.meshgrid(centres, centres, centres + size / 2, indexing="ij")
    q = np.stack([np.abs(x) - 0.03, np.abs(y) - 0.02, np.abs(z - 0.025) - 0.025], axis=-1)
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    sdf = outside + np.minimum(q.max(axis=-1), 0.0)
    return np.clip(sdf / (4 * size / n), -1.0, 1.0).astype(np.float32)


@pytest.fixture(scope="module")
def box_prior():
    volume = TSDFVolume(_box_tsdf(), 0.30, (-0.15, -0.15, 0.0))
    low, high = volume.object_bbox()
    points = torch.as_tensor(volume.object_points(), dtype=torch.float32)
    return scene_prior(low, high, points), grasp_prior(low, high), points


def test_samples_are_feasible_and_log_prob_is_truncated(box_prior):
    prior, paper, _ = box_prior
    assert isinstance(prior, FeasibleGraspPrior) and prior.event_shape == (7,)
    torch.manual_seed(0)
    h = prior.sample((300,))
    assert h.shape == (300, 7) and prior.feasible(h).all()
    lp = prior.log_prob(h)
    torch.testing.assert_close(lp, paper.log_prob(h) - prior.log_normalizer)
    assert 0.0 < prior.log_normalizer.exp() < 0.5  # most paper draws hit the table
    # a top-down grasp at the box centre, TCP 1 cm above the table: the fingers hit the table
    low_grasp = torch.tensor([0.0, 0.0, 0.01, *top_down_quaternion()], dtype=h.dtype)
    high_grasp = torch.tensor([0.0, 0.0, 0.049, *top_down_quaternion()], dtype=h.dtype)
    assert prior.log_prob(low_grasp).item() == float("-inf")
    assert torch.isfinite(prior.log_prob(high_grasp))
    # inside the feasible set the gradient is the paper prior's
    x = h[:5].clone().requires_grad_(True)
    prior.log_prob(x).sum().backward()
    y = h[:5].clone().requires_grad_(True)
    paper.log_prob(y).sum().backward()
    torch.testing.assert_close(x.grad, y.grad)


def test_sampling_is_reproducible(box_prior):
    prior = box_prior[0]
    torch.manual_seed(3)
    a = prior.sample((50,))
    torch.manual_seed(3)
    assert torch.equal(a, prior.sample((50,)))


def test_no_room_for_the_hand_is_a_clear_error():
    # a 1 mm tall box: every grasp in it puts the fingers into the table
    paper = grasp_prior([0.0, 0.0, 0.0], [0.01, 0.01, 0.001])
    tight = FeasibleGraspPrior(paper, torch.zeros(0, 3), ClearanceConfig(max_draws=20_000))
    with pytest.raises(NoFeasibleGraspError, match="clear what V shows"):
        tight.sample((10,))


def test_context_prior_matches_the_scene_prior(box_prior):
    grid = _box_tsdf()
    volume = TSDFVolume(grid, 0.30, (-0.15, -0.15, 0.0))
    low, high = volume.object_bbox()
    ctx = pack_context(
        np.stack([grid, grid]), np.zeros((2, 4)), np.stack([low] * 2), np.stack([high] * 2)
    )
    prior = ContextGraspPrior()(ctx)
    assert prior.batch_shape == (2,) and prior.event_shape == (7,)
    torch.manual_seed(0)
    h = prior.sample((20,))
    assert h.shape == (20, 2, 7) and prior.feasible(h).all()
    paper = ContextGraspPrior(PriorConfig(kind="paper"))(ctx)
    assert not isinstance(paper, FeasibleGraspPrior) and paper.batch_shape == (2,)
    with pytest.raises(ValueError, match="kind"):
        PriorConfig(kind="loose")


@pytest.mark.slow
def test_v_only_check_agrees_with_the_true_approach():
    """The prior's test (table plane + TSDF points) against the trial's approach in the true
    scene (exact meshes), on draws of the paper's prior, and collisions of the default prior."""
    with GraspSimulator("train") as sim:
        scene = sim.sample_scene(2)
        feasible = sim.prior(scene)
        torch.manual_seed(0)
        paper = feasible.base.sample((300,)).double()
        sim.world(scene.latent)
        trial = sim.trial
        agree = 0
        v_only = feasible.feasible(paper)
        for h, ok in zip(paper.numpy(), v_only, strict=True):
            q = h[3:] / np.linalg.norm(h[3:])
            trial.reset()
            trial._place_hand(h[:3] - trial.config.pregrasp_distance * _approach(q), q)
            free = not trial.in_collision() and trial.approach(h[:3], q)
            agree += free == bool(ok)
        assert agree / len(paper) >= 0.97
        draws = feasible.sample((40,)).double().numpy()
        reasons = [o.reason for o in sim.simulate_many(draws, scene)]
        assert reasons.count("collision") <= 2


def _approach(q):
    from sbi_manifold.rotations import quaternion_to_matrix

    return quaternion_to_matrix(q)[:, 2]


def test_point_check_is_the_swept_hand_grid_read_point_by_point():
    """``clear_of_points`` against a direct reading of the swept hand's grid, one (grasp,
    point) pair at a time, with points inside, next to and far outside the grid on every side
    (where the vectorised index reads the grid's free border)."""
    boxes = open_hand_boxes(as_hand("robotiq_3f"))
    distance, margin = 0.05, 0.004
    grid = swept_hand(boxes, distance, margin)
    occ = grid.occupied.numpy()
    g = torch.Generator().manual_seed(3)
    h = torch.cat([torch.rand(60, 3, generator=g) * 0.1, torch.randn(60, 4, generator=g)], 1)
    h[:, 3:] /= h[:, 3:].norm(dim=1, keepdim=True)
    points = torch.rand(40, 3, generator=g) * 0.6 - 0.25  # near the hand and well beyond it
    expected = np.ones(len(h), dtype=bool)
    for i, hi in enumerate(h.double().numpy()):
        R = quaternion_to_matrix(torch.as_tensor(hi[3:])).numpy()
        for p in points.double().numpy():
            k = np.floor(((p - hi[:3]) @ R - grid.origin) / grid.cell).astype(int)
            if np.all(k >= 0) and np.all(k < occ.shape) and occ[tuple(k)]:
                expected[i] = False
    got = clear_of_points(h, points, boxes, distance, margin)
    assert 0 < expected.sum() < len(h)  # both answers occur
    # float64 reference against float32 arithmetic: only a point within rounding of a cell face
    # may differ, which these random draws do not give
    assert np.array_equal(got.numpy(), expected)
