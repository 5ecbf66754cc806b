"""Toy tasks: exact samplers, likelihoods and modes agree with their closed forms."""

import math

import numpy as np
import pytest
import torch

from sbi_manifold.rotations import quaternion_to_matrix
from simulators.toy import DirectionTask, PoseTask, RotationTask, get_task
from simulators.toy.exact import ExactRatioEstimator
from simulators.toy.geometry import (
    bingham_sample,
    power_spherical_sample,
    rotation_form,
    uniform_sphere,
)

# Tiny networks and batches: one thread is faster, and the machine is shared.
torch.set_num_threads(1)

TASKS = [DirectionTask(), RotationTask(), PoseTask()]


def _second_moment(q: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    w = np.full(len(q), 1.0 / len(q)) if w is None else w
    return np.einsum("n,ni,nj->ij", w, q, q)


def test_rotation_matrix_is_orthogonal_and_matches_torch():
    q = uniform_sphere(50, 4, np.random.default_rng(0))
    r = quaternion_to_matrix(q)
    assert np.allclose(r @ np.swapaxes(r, -1, -2), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(r), 1.0)
    assert np.allclose(quaternion_to_matrix(torch.tensor(q)).numpy(), r)
    assert np.allclose(quaternion_to_matrix(-q), r)


def test_rotation_form_is_the_quadratic_form_of_a_rotated_product():
    rng = np.random.default_rng(1)
    a, b = rng.standard_normal(3), rng.standard_normal(3)
    k = rotation_form(a, b)
    q = uniform_sphere(20, 4, rng)
    lhs = np.einsum("i,nij,j->n", a, quaternion_to_matrix(q), b)
    assert np.allclose(lhs, np.einsum("ni,ij,nj->n", q, k, q))
    assert np.allclose(k, k.T)


def test_bingham_sampler_matches_importance_weights():
    rng = np.random.default_rng(2)
    a = 5 * rotation_form([1, 0, 0], [0.6, 0.8, 0]) + 3 * rotation_form([0, 0, 1], [0, 1, 0])
    draws = bingham_sample(a, 40_000, rng)
    assert np.allclose(np.linalg.norm(draws, axis=1), 1.0)
    u = uniform_sphere(400_000, 4, rng)
    logw = np.einsum("ni,ij,nj->n", u, a, u)
    w = np.exp(logw - logw.max())
    w /= w.sum()
    # Monte Carlo error of either estimate is about 0.003 at these sizes.
    assert np.abs(_second_moment(draws) - _second_moment(u, w)).max() < 0.015


def test_power_spherical_sampler_mean_cosine():
    rng = np.random.default_rng(3)
    mu = uniform_sphere(1, 3, rng)
    kappa = 10.0
    x = power_spherical_sample(np.repeat(mu, 50_000, 0), kappa, rng)
    # In 3-D, t = mu.x = 2B - 1 with B ~ Beta(1 + kappa, 1): E t = 2 (k+1)/(k+2) - 1.
    assert abs((x @ mu[0]).mean() - (2 * (kappa + 1) / (kappa + 2) - 1)) < 0.005


@pytest.mark.parametrize("task", TASKS, ids=lambda t: t.name)
def test_simulator_shapes_seeds_and_prior(task):
    theta, x = task.sample_joint(64, seed=0)
    assert theta.dtype == torch.float32 and x.dtype == torch.float32
    assert theta.shape == (64, task.manifold.D) and x.shape == (64, *task.x_shape)
    task.manifold.check(theta)
    theta2, x2 = task.sample_joint(64, seed=0)
    assert torch.equal(theta, theta2) and torch.equal(x, x2)
    assert not torch.equal(x, task.simulator(theta, seed=1))
    assert task.simulator(theta[0], seed=0).shape == task.x_shape
    assert torch.isfinite(task.prior.log_prob(theta)).all()


@pytest.mark.parametrize("task", TASKS, ids=lambda t: t.name)
def test_reference_posterior_and_mode(task):
    theta, x = task.sample_joint(1, seed=4)
    ref = task.reference_posterior(x[0], 2000, seed=0)
    assert ref.shape == (2000, task.manifold.D)
    task.manifold.check(ref, atol=1e-5)
    mode = task.posterior_mode(x[0])
    # The mode beats every reference draw and small perturbations of itself.
    lp_mode = task.log_posterior(mode[None].double(), x[0].double())
    assert (task.log_posterior(ref.double(), x[0].double()) <= lp_mode + 1e-6).all()
    wiggle = task.manifold.expmap(
        mode.double().expand(100, -1),
        task.manifold.proju(mode.double(), 1e-3 * torch.randn(100, task.manifold.D).double()),
    )
    assert (task.log_posterior(wiggle, x[0].double()) <= lp_mode + 1e-9).all()


def test_direction_uniform_posterior_is_power_spherical_at_x():
    task = DirectionTask(concentration=10.0)
    _, x = task.sample_joint(1, seed=5)
    ref = task.reference_posterior(x[0], 20_000, seed=1)
    assert abs(float((ref @ x[0]).mean()) - (2 * 11 / 12 - 1)) < 0.01
    assert torch.allclose(task.posterior_mode(x[0]), x[0] / x[0].norm())


def test_direction_informative_prior_reference_matches_importance_weights():
    task = DirectionTask(concentration=8.0, prior_mean=(0.0, 0.0, 1.0), prior_concentration=15.0)
    x = torch.tensor([1.0, 0.0, 0.0])
    ref = task.reference_posterior(x, 20_000, seed=2)
    u = torch.as_tensor(uniform_sphere(400_000, 3, np.random.default_rng(3)))
    w = torch.softmax(task.log_posterior(u, x.double()), 0)
    assert (ref.double().mean(0) - (w[:, None] * u).sum(0)).abs().max() < 0.01
    mode = task.posterior_mode(x)
    assert 0.1 < float(mode[2]) < 0.99 and abs(float(mode[1])) < 1e-6


def test_rotation_log_likelihood_is_the_bingham_form():
    task = RotationTask()
    _, x = task.sample_joint(1, seed=6)
    q = torch.as_tensor(uniform_sphere(30, 4, np.random.default_rng(7)))
    a = torch.as_tensor(task.bingham_matrix(x[0]))
    diff = task.log_likelihood(q, x[0].double()) - torch.einsum("ni,ij,nj->n", q, a, q)
    assert diff.std() < 1e-9
    assert torch.allclose(task.log_likelihood(q, x[0]), task.log_likelihood(-q, x[0]))


def test_pose_reference_marginals():
    task = PoseTask()
    # A pose well inside the box, so that the truncation does not shift the marginals.
    seed = next(s for s in range(100) if task.sample_joint(1, seed=s)[0][0, :3].abs().max() < 0.6)
    theta, x = task.sample_joint(1, seed=seed)
    ref = task.reference_posterior(x[0], 4000, seed=3).double()
    assert (ref[:, :3].abs() <= task.box).all()
    # Position given orientation is Gaussian with mean mbar - R(q) vbar and variance s^2 / K.
    q = ref[:, 3:].numpy()
    mean = np.stack([task._position_mean(x[0], qi) for qi in q])
    resid = ref[:, :3].numpy() - mean
    assert abs(resid.std() - task.noise / math.sqrt(3)) < 0.005
    assert np.abs(resid.mean(0)).max() < 0.005


def test_exact_ratio_estimator_protocol():
    task = RotationTask()
    est = ExactRatioEstimator(task)
    theta, x = task.sample_joint(5, seed=9)
    assert est(theta, x).shape == (5,)
    emb = est.embed(x[:1])
    assert est.log_ratio_from_embedding(theta, emb).shape == (5,)
    assert torch.allclose(est(theta, x), task.log_likelihood(theta, x))


def test_bad_inputs():
    with pytest.raises(ValueError, match="concentration"):
        DirectionTask(concentration=0.0)
    with pytest.raises(ValueError, match="prior_mean"):
        DirectionTask(prior_mean=(1.0, 1.0, 0.0), prior_concentration=1.0)
    with pytest.raises(ValueError, match="noise"):
        RotationTask(noise=-1.0)
    with pytest.raises(ValueError, match="markers"):
        PoseTask(markers=((1.0, 0.0, 0.0),))
    with pytest.raises(ValueError, match="name"):
        get_task("spiral")
    task = DirectionTask()
    with pytest.raises(ValueError, match="theta"):
        task.simulator(torch.ones(4, 3))
    with pytest.raises(ValueError, match="x must have shape"):
        task.reference_posterior(torch.ones(4), 10)
    with pytest.raises(ValueError, match="seed"):
        task.sample_prior(3, seed="a")
    with pytest.raises(ValueError, match="n must be"):
        task.sample_prior(0)
