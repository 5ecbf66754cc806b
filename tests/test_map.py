"""Riemannian MAP / MLE: lands on known modes, respects the manifold and the prior's support."""

import pytest
import torch
from sbi.utils import BoxUniform
from torch import nn

from sbi_manifold.distributions import (
    HypersphericalUniform,
    PowerSpherical,
    ProductDistribution,
    UniformBox,
)
from sbi_manifold.inference.map import (
    Stopping,
    factor_step_sizes,
    riemannian_map,
    support_box,
)
from sbi_manifold.inference.posterior import ManifoldPosterior
from sbi_manifold.manifolds import BlockGeometry, Euclidean, Product, Quaternion, Sphere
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


def test_map_without_bounds_stays_in_a_support_it_cannot_project_onto():
    # log f(theta) = theta on [-1, 1] with the box unknown to the optimiser: steps that reach
    # -inf are undone and shortened, so the estimate approaches 1 from inside (the fallback).
    def objective(theta):
        return theta[:, 0] + torch.where(theta.abs().max(-1).values > 1, float("-inf"), 0.0)

    init = UniformBox(-torch.ones(1), torch.ones(1)).sample((200,))
    res = riemannian_map(objective, Euclidean(1), init, num_iter=200, learning_rate=0.05)
    assert 0.99 < float(res.point) <= 1.0


class GaussianRatio(nn.Module):
    """log r(theta, x) = -|theta - x|^2 / (2 sigma^2): an isotropic Gaussian likelihood."""

    def __init__(self, sigma: float = 0.5):
        super().__init__()
        self.sigma = sigma

    def forward(self, theta, x, context=None):
        return -((theta - x) ** 2).sum(-1) / (2 * self.sigma**2)


# Coordinates within which a MAP on the box's boundary must land on the exact mode.
BOX_TOL = 1e-3


@pytest.mark.parametrize("box", ["uniform_box", "sbi_box_uniform"])
@pytest.mark.parametrize("optimizer", ["adam", "sgd"])
@pytest.mark.parametrize("centre", [(2.0, 0.3), (1.5, -2.0)])
def test_map_on_the_box_boundary_is_the_projected_likelihood_mode(box, optimizer, centre):
    # Flat prior on [-1, 1]^2, isotropic Gaussian likelihood centred outside it: the posterior
    # mode is the projection clamp(centre, -1, 1), on an edge (2, 0.3) or a corner (1.5, -2).
    low, high = -torch.ones(2), torch.ones(2)
    prior = UniformBox(low, high) if box == "uniform_box" else BoxUniform(low, high)
    post = ManifoldPosterior(GaussianRatio(), prior, Euclidean(2))
    x = torch.tensor(centre)
    res = post.map(x, num_iter=300, optimizer=optimizer, seed=0, return_result=True)
    assert (res.point - x.clamp(-1, 1)).abs().max() < BOX_TOL
    assert torch.isfinite(prior.log_prob(res.points)).all()  # inside the support, high included
    assert ((res.points >= low) & (res.points <= high)).all()
    # The value on the edge beats every interior point the old undo-and-halve rule stalled at.
    assert float(res.value) > float(post.log_prob(x.clamp(-1, 1) * 0.99, x))


@pytest.mark.parametrize("optimizer", ["adam", "sgd"])
def test_map_pose_with_the_mode_on_the_box_face(optimizer):
    # R^3 x S^3: the markers seen far outside a small position box; the exact mode has the
    # clipped position (x on the face x = b) and the orientation that best fits it.
    task = PoseTask(box=0.2)
    theta = torch.tensor([0.5, -0.1, 0.05, 0.9, 0.1, -0.3, 0.2], dtype=torch.float64)
    theta[3:] /= theta[3:].norm()
    x = task.simulator(theta, seed=0)
    post = _posterior(task)
    lr = (0.008, 0.005) if optimizer == "adam" else (1e-3, 1e-3)
    res = post.map(x, learning_rate=lr, optimizer=optimizer, seed=1, return_result=True)
    mode = task.posterior_mode(x)
    assert float(mode[0]) == pytest.approx(task.box)
    assert float((res.point[:3] - mode[:3]).abs().max()) < BOX_TOL
    assert float(Quaternion().dist(res.point[3:], mode[3:])) < TOL
    assert abs(float(res.point[0]) - task.box) < 1e-6  # exactly on the face
    assert (res.points[:, :3].abs() <= task.box).all()
    assert _on_manifold(task.manifold, res.points)


def test_projected_steps_slide_along_the_edge():
    # One start on the edge x = 1, far from the mode (1, 0.3) of a likelihood centred at
    # (2, 0.3): the projected step keeps the start moving along the edge.
    bounds = (-torch.ones(2), torch.ones(2))
    centre = torch.tensor([[2.0, 0.3]])

    def objective(theta):
        return -((theta - centre) ** 2).sum(-1) / 0.5

    init = torch.tensor([[1.0, -0.9]])
    for optimizer, lr in (("sgd", 0.05), ("adam", 0.02)):
        res = riemannian_map(
            objective,
            Euclidean(2),
            init,
            num_iter=300,
            learning_rate=lr,
            optimizer=optimizer,
            bounds=bounds,
        )
        assert (res.point - torch.tensor([1.0, 0.3])).abs().max() < BOX_TOL


def test_bounds_one_box_per_start_and_initial_points_projected():
    # Two starts with boxes [0, 1] and [2, 3]: each climbs to its own upper bound; a start
    # given outside its box is projected onto it first.
    init = torch.tensor([[0.5], [5.0]])
    bounds = (torch.tensor([[0.0], [2.0]]), torch.tensor([[1.0], [3.0]]))
    res = riemannian_map(
        lambda t: -((t[:, 0] - 10.0) ** 2),
        Euclidean(1),
        init,
        num_to_optimize=2,
        num_iter=100,
        learning_rate=0.1,
        bounds=bounds,
    )
    assert torch.allclose(res.points[:, 0], torch.tensor([3.0, 1.0]))


def test_support_box_reads_boxes_off_priors():
    manifold = Product(Euclidean(3), Quaternion())
    box = UniformBox(torch.tensor([0.0, -1.0, 0.5]), torch.tensor([1.0, 1.0, 2.0]))
    low, high = support_box(ProductDistribution([box, HypersphericalUniform(4)]), manifold)
    assert torch.equal(low[:3], box.low) and torch.equal(high[:3], box.high)
    assert torch.isinf(low[3:]).all() and (low[3:] < 0).all() and (high[3:] > 0).all()
    # sbi's BoxUniform excludes `high`: the bound is the float just below it
    low, high = support_box(BoxUniform(torch.zeros(2), torch.ones(2)), Euclidean(2))
    assert (high < 1).all() and (high > 1 - 1e-6).all() and torch.equal(low, torch.zeros(2))
    assert torch.isfinite(BoxUniform(torch.zeros(2), torch.ones(2)).log_prob(high))
    # float64 priors, float32 iterates: bounds rounded inwards
    wide = UniformBox(
        torch.tensor([0.1], dtype=torch.float64), torch.tensor([0.7], dtype=torch.float64)
    )
    low, high = support_box(wide, Euclidean(1))
    assert low.dtype == torch.float32 and float(low) >= 0.1 and float(high) <= 0.7
    # batched (conditional) boxes keep their batch shape
    batched = UniformBox(torch.zeros(5, 2), torch.ones(5, 2))
    assert support_box(batched, Euclidean(2))[0].shape == (5, 2)
    # no box: None; a box on coordinates the manifold curves is ignored
    assert support_box(PowerSpherical(torch.tensor([0.0, 0.0, 1.0]), 5.0), Sphere(2)) is None
    assert support_box(UniformBox(-torch.ones(3), torch.ones(3)), Sphere(2)) is None
    with pytest.raises(ValueError, match="event_shape"):
        support_box(box, manifold)


def test_bad_bounds():
    manifold = Product(Euclidean(1), Sphere(1))
    init = torch.tensor([[0.0, 1.0, 0.0]])
    fn = lambda t: -(t**2).sum(-1)  # noqa: E731
    with pytest.raises(ValueError, match="Euclidean factors"):
        riemannian_map(fn, manifold, init, bounds=(-torch.ones(3), torch.ones(3)))
    with pytest.raises(ValueError, match="shape"):
        riemannian_map(fn, manifold, init, bounds=(-torch.ones(2), torch.ones(2)))
    inf = torch.tensor([torch.inf, torch.inf])
    with pytest.raises(ValueError, match="low <= high"):
        riemannian_map(
            fn,
            manifold,
            init,
            bounds=(torch.cat([torch.ones(1), -inf]), torch.cat([-torch.ones(1), inf])),
        )


def test_sgd_with_the_paper_steps_reaches_a_sharp_mode():
    """Fixed steps (0.008, 0.005) on a sharp pose posterior: backtracking keeps ascent monotone
    and lands on the exact mode (without it the iterates oscillate far below it)."""
    task = PoseTask(noise=0.1)
    post = _posterior(task)
    h_true = torch.tensor([0.2, -0.3, 0.5, 0.9, 0.3, -0.2, 0.2])
    h_true[3:] = h_true[3:] / h_true[3:].norm()
    x = task.simulator(h_true, seed=3)
    mode = task.posterior_mode(x)
    res = post.map(
        x, num_iter=300, learning_rate=(0.008, 0.005), optimizer="sgd", seed=0, return_result=True
    )
    assert float((res.point[:3] - mode[:3]).norm()) < 0.01
    assert float(Quaternion().dist(res.point[3:], mode[3:])) < 0.02
    assert float(res.value) >= float(post.log_prob(mode, x)) - 1e-2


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
    # Starts scored off the manifold (here 3 z scores above every unit vector) are refused.
    init = torch.tensor([[0.0, 0.0, 3.0], [0.0, 1.0, 0.0]])
    with pytest.raises(ValueError, match="init must hold unit vectors"):
        riemannian_map(lambda t: t[..., 2], Sphere(2), init)
    with pytest.raises(ValueError, match="init has 1 point"):
        riemannian_map(lambda t: t[..., 2], Sphere(2), torch.tensor([[float("nan"), 0.0, 1.0]]))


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


@pytest.mark.parametrize("optimizer", ["adam", "sgd"])
def test_geoopt_backend_reaches_the_closed_form_modes(optimizer):
    """geoopt's RiemannianAdam / RiemannianSGD path lands where the block path does."""
    rate = 0.01
    informative = DirectionTask(
        concentration=8.0, prior_mean=(0.0, 0.0, 1.0), prior_concentration=20.0
    )
    x = torch.tensor([1.0, 0.0, 0.0])
    post = _posterior(informative)
    kw = dict(num_iter=300, seed=2, optimizer=optimizer, learning_rate=rate, backend="geoopt")
    map_, mle = post.map(x, **kw), post.map(x, prior=False, **kw)
    assert float(informative.manifold.dist(map_, informative.posterior_mode(x))) < TOL
    assert float(informative.manifold.dist(mle, x)) < TOL
    rotation = RotationTask()
    _, xr = rotation.sample_joint(1, seed=3)
    res = _posterior(rotation).map(xr[0], return_result=True, **{**kw, "seed": 4})
    assert float(rotation.manifold.dist(res.point, rotation.posterior_mode(xr[0]))) < TOL
    assert _on_manifold(rotation.manifold, res.points)
    pose = PoseTask()
    _, xp = pose.sample_joint(1, seed=5)
    lr = (0.008, 0.005) if optimizer == "adam" else (1e-3, 1e-3)
    est = _posterior(pose).map(xp[0], **{**kw, "seed": 6, "learning_rate": lr})
    mode = pose.posterior_mode(xp[0])
    assert float((est[:3] - mode[:3]).norm()) < 0.01
    assert float(Quaternion().dist(est[3:], mode[3:])) < 2 * TOL
    # On the box's boundary: the projection of the likelihood's mode.
    box = ManifoldPosterior(
        GaussianRatio(), UniformBox(-torch.ones(2), torch.ones(2)), Euclidean(2)
    )
    est = box.map(torch.tensor([2.0, 0.3]), **{**kw, "learning_rate": 0.05})
    assert (est - torch.tensor([1.0, 0.3])).abs().max() < BOX_TOL
    with pytest.raises(ValueError, match="backend"):
        post.map(x, backend="jax")


@pytest.mark.parametrize("backend", ["block", "geoopt"])
@pytest.mark.parametrize("optimizer", ["sgd", "adam"])
def test_stopping_ends_the_steps_once_they_gain_less_than_the_tolerance(backend, optimizer):
    # A concave bowl on R^2 x S^2 with its mode at (0.3, -0.2) and the pole: the steps reach it
    # long before 400, and then gain nothing; the stop must end them there (SGD: at the mode;
    # Adam's values oscillate, so its running best may stall a little short of it).
    pole = torch.tensor([0.0, 0.0, 1.0])

    def objective(theta):
        return -((theta[:, :2] - torch.tensor([0.3, -0.2])) ** 2).sum(-1) + theta[:, 2:] @ pole

    manifold = Product([Euclidean(2), Sphere(2)])
    init = torch.cat([torch.zeros(50, 2), torch.nn.functional.normalize(torch.ones(50, 3))], -1)
    kw = dict(num_iter=400, learning_rate=0.05, optimizer=optimizer, backend=backend)
    full = riemannian_map(objective, manifold, init, **kw)
    stop = Stopping(tolerance=1e-6, patience=10)
    early = riemannian_map(objective, manifold, init, stop=stop, **kw)
    assert full.history.shape == (401,)
    steps = len(early.history) - 1
    assert 10 <= steps < 400
    assert float(early.history[-1] - early.history[-11]) <= 1e-6  # the rule, at the last step
    assert float(early.history[-2] - early.history[-12]) > 1e-6  # and not one step before
    torch.testing.assert_close(early.history, full.history[: steps + 1])
    if optimizer == "sgd":
        assert float(full.value - early.value) < 1e-4
        torch.testing.assert_close(early.point[:2], torch.tensor([0.3, -0.2]), atol=0.01, rtol=0)


def test_stopping_rejects_a_rule_that_cannot_stop_or_always_would():
    init = torch.zeros(3, 1)
    for stop in (Stopping(1e-3, 0), Stopping(-1.0, 5)):
        with pytest.raises(ValueError, match="patience >= 1 and tolerance >= 0"):
            riemannian_map(lambda t: -(t**2).sum(-1), Euclidean(1), init, stop=stop)
