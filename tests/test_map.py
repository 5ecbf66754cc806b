"""Riemannian MAP / MLE: lands on known modes, respects the manifold and the prior's support."""

import pytest
import torch

from sbi_manifold.distributions import UniformBox
from sbi_manifold.inference.map import BlockGeometry, factor_step_sizes, riemannian_map
from sbi_manifold.inference.posterior import ManifoldPosterior
from sbi_manifold.manifolds import Euclidean, Product, Quaternion, Sphere
from simulators.toy import DirectionTask, PoseTask, RotationTask
from simulators.toy.exact import ExactRatioEstimator

# Tiny networks and batches: one thread is faster, and the machine is shared.
torch.set_num_threads(1)

# Angles (radians) within which a MAP must land on the exact mode.
TOL = 0.01


def _posterior(task):
    return ManifoldPosterior(ExactRatioEstimator(task), task.prior)


def _on_manifold(manifold, points, atol=1e-6):
    return float((manifold.projx(points) - points).abs().max()) <= atol


def test_map_uniform_prior_direction_is_the_observation():
    task = DirectionTask(concentration=10.0)
    _, x = task.sample_joint(3, seed=0)
    post = _posterior(task)
    for xi in x:
        est = post.map(xi, num_iter=200, seed=1)
        assert float(task.manifold.dist(est, task.posterior_mode(xi))) < TOL
        assert _on_manifold(task.manifold, est)


def test_map_and_mle_with_an_informative_prior():
    task = DirectionTask(concentration=8.0, prior_mean=(0.0, 0.0, 1.0), prior_concentration=20.0)
    x = torch.tensor([1.0, 0.0, 0.0])
    post = _posterior(task)
    map_ = post.map(x, num_iter=300, seed=2)
    mle = post.map(x, num_iter=300, seed=2, prior=False)
    dist = task.manifold.dist
    assert float(dist(map_, task.posterior_mode(x))) < TOL
    # The likelihood alone peaks at x itself; the prior pulls the MAP towards (0, 0, 1).
    assert float(dist(mle, x)) < TOL
    assert float(dist(map_, mle)) > 0.5


def test_map_rotation_lands_on_the_bingham_mode_either_sign():
    task = RotationTask()
    _, x = task.sample_joint(2, seed=3)
    post = _posterior(task)
    for xi in x:
        res = post.map(xi, seed=4, return_result=True)
        assert float(task.manifold.dist(res.point, task.posterior_mode(xi))) < TOL
        assert _on_manifold(task.manifold, res.points)
        # The best value over starts never decreases, and beats the best initial draw.
        assert (res.history[1:] >= res.history[:-1]).all()
        assert res.value >= res.history[0]


@pytest.mark.parametrize("optimizer", ["adam", "sgd"])
def test_map_pose_with_per_factor_steps(optimizer):
    task = PoseTask()
    _, x = task.sample_joint(1, seed=5)
    post = _posterior(task)
    lr = (0.008, 0.005) if optimizer == "adam" else (1e-3, 1e-3)
    res = post.map(x[0], learning_rate=lr, optimizer=optimizer, seed=6, return_result=True)
    mode = task.posterior_mode(x[0])
    pos_err = float((res.point[:3] - mode[:3]).norm())
    rot_err = float(Quaternion().dist(res.point[3:], mode[3:]))
    assert pos_err < 0.01 and rot_err < 2 * TOL
    assert _on_manifold(task.manifold, res.points)
    assert (res.points[:, :3].abs() <= task.box).all()


def test_map_stays_in_a_box_support():
    # log p(theta) = theta on [-1, 1]: the maximiser is the boundary theta = 1; steps that leave
    # the box are undone and shortened, so the estimate approaches 1 from inside.
    prior = UniformBox(-torch.ones(1), torch.ones(1))
    init = prior.sample((200,))

    def objective(theta):
        return (
            theta[:, 0]
            + prior.log_prob(theta.clamp(-1, 1))
            + torch.where(theta.abs().max(-1).values > 1, float("-inf"), 0.0)
        )

    res = riemannian_map(objective, Euclidean(1), init, num_iter=200, learning_rate=0.05)
    assert 0.99 < float(res.point) <= 1.0


def test_map_time_budget_7d_small_head():
    """1000 prior draws scored, 100 optimised for 300 steps, 7-D: well inside a second."""
    import time

    task = PoseTask()
    _, x = task.sample_joint(1, seed=7)
    post = _posterior(task)
    post.map(x[0], num_iter=5)
    start = time.perf_counter()
    post.map(x[0], num_init_samples=1000, num_iter=300, learning_rate=(0.008, 0.005))
    # Generous bound for a shared machine; benchmarks/compare_sbi.py reports the number.
    assert time.perf_counter() - start < 5.0


def test_bad_arguments():
    task = PoseTask()
    post = _posterior(task)
    x = task.sample_joint(1, seed=8)[1][0]
    with pytest.raises(ValueError, match="learning_rate"):
        post.map(x, learning_rate=(0.1, 0.1, 0.1))
    with pytest.raises(ValueError, match="learning_rate"):
        factor_step_sizes(Product(Euclidean(3), Quaternion()), -1.0)
    with pytest.raises(ValueError, match="optimizer"):
        post.map(x, optimizer="lbfgs")
    with pytest.raises(ValueError, match="num_init_samples"):
        post.map(x, num_init_samples=0)
    with pytest.raises(ValueError, match="init"):
        riemannian_map(lambda t: t.sum(-1), Sphere(2), torch.ones(5, 4))
    with pytest.raises(ValueError, match="every initial point"):
        riemannian_map(
            lambda t: torch.full(t.shape[:1], float("nan")), Sphere(2), Sphere(2).random(5)
        )


def test_block_geometry_matches_the_manifold_methods():
    manifold = Product(Euclidean(3), Quaternion(), Sphere(2), Euclidean(1))
    gen = torch.Generator().manual_seed(0)
    x = manifold.random(50, generator=gen)
    u = manifold.proju(x, torch.randn(50, manifold.D, generator=gen))
    geo = BlockGeometry(manifold)
    assert torch.allclose(geo.proju(x, 3 * u + x), manifold.proju(x, 3 * u + x), atol=1e-5)
    assert torch.allclose(geo.expmap(x, u), manifold.expmap(x, u), atol=1e-5)
    assert torch.allclose(geo.projx(2 * x), manifold.projx(2 * x), atol=1e-6)
    assert torch.equal(geo.expmap(x, torch.zeros_like(u)), geo.projx(x))
    assert BlockGeometry(Euclidean(2)).expmap(x[:, :2], u[:, :2]).equal(x[:, :2] + u[:, :2])
