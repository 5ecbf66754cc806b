"""SIR and Riemannian MCMC: samples stay on the manifold and match exact posteriors."""

import math

import numpy as np
import pytest
import torch

from sbi_manifold.inference.mcmc import initial_step_sizes, metropolis, sir
from sbi_manifold.inference.posterior import ManifoldPosterior
from sbi_manifold.manifolds import Euclidean, Product, Quaternion, Sphere
from simulators.toy import DirectionTask, PoseTask, RotationTask
from simulators.toy.exact import ExactRatioEstimator

# Tiny networks and batches: one thread is faster, and the machine is shared.
torch.set_num_threads(1)


def _posterior(task):
    return ManifoldPosterior(ExactRatioEstimator(task), task.prior)


def _on_manifold(manifold, points, atol=1e-5):
    return float((manifold.projx(points) - points).abs().max()) <= atol


def _quat_moment(q):
    return (q[:, :, None] * q[:, None, :]).mean(0)


def test_metropolis_on_a_gaussian_in_the_plane():
    # Target N(mu, diag(s^2)): a flat-space check of the symmetric random walk.
    mu, s = torch.tensor([1.0, -2.0]), torch.tensor([0.5, 2.0])

    def log_prob(t):
        return -0.5 * (((t - mu) / s) ** 2).sum(-1)

    gen = torch.Generator().manual_seed(0)
    init = mu + s * torch.randn(100, 2, generator=gen)
    res = metropolis(
        log_prob, Euclidean(2), init, num_samples=10_000, warmup=200, thin=2, generator=gen
    )
    assert (res.samples.mean(0) - mu).abs().max() < 0.1
    assert (res.samples.std(0) / s - 1).abs().max() < 0.06
    assert 0.15 < float(res.acceptance_rate.mean()) < 0.5


@pytest.mark.parametrize("mcmc_method", ["rw", "mala"])
def test_mcmc_direction_matches_power_spherical(mcmc_method):
    task = DirectionTask(concentration=10.0)
    _, x = task.sample_joint(1, seed=0)
    samples, info = _posterior(task).sample(
        (4000,), x[0], method="mcmc", mcmc_method=mcmc_method, seed=1, return_info=True
    )
    assert samples.shape == (4000, 3)
    assert _on_manifold(task.manifold, samples)
    # Exact: E[theta . x] = 2 (k+1)/(k+2) - 1 = 0.8333; chains are correlated, so a loose bound.
    assert abs(float((samples @ x[0]).mean()) - 0.8333) < 0.02
    low, high = (0.15, 0.5) if mcmc_method == "rw" else (0.4, 0.8)
    assert low < float(info.acceptance_rate.mean()) < high
    assert "acceptance rate" in info.summary()


def test_mcmc_rotation_matches_the_bingham_reference():
    task = RotationTask()
    _, x = task.sample_joint(1, seed=2)
    samples = _posterior(task).sample((4000,), x[0], method="mcmc", seed=3)
    ref = task.reference_posterior(x[0], 20_000, seed=4)
    assert _on_manifold(task.manifold, samples)
    assert (_quat_moment(samples) - _quat_moment(ref)).abs().max() < 0.03


def test_mcmc_pose_matches_the_reference_on_both_factors():
    task = PoseTask()
    _, x = task.sample_joint(1, seed=5)
    post = _posterior(task)
    samples, info = post.sample(
        (4000,), x[0], method="mcmc", mcmc_method="mala", seed=6, return_info=True
    )
    ref = task.reference_posterior(x[0], 20_000, seed=7)
    assert _on_manifold(task.manifold, samples)
    assert (samples[:, :3].mean(0) - ref[:, :3].mean(0)).abs().max() < 0.01
    assert (samples[:, :3].std(0) / ref[:, :3].std(0) - 1).abs().max() < 0.1
    assert (_quat_moment(samples[:, 3:]) - _quat_moment(ref[:, 3:])).abs().max() < 0.03
    assert len(info.factor_step_sizes) == 2


def test_default_mcmc_matches_the_exact_posteriors():
    """The posterior's MCMC defaults, 100 chains started from SIR draws, 100 warm-up steps and
    thin 3 (130 steps in all, the setting benchmarks/map_speed.py times against the 0.1 s
    target): the exact posteriors, within the error of as many independent draws."""
    fast = dict(method="mcmc")
    task = DirectionTask(concentration=10.0)
    _, x = task.sample_joint(3, seed=10)
    errors = []
    for i in range(3):
        samples = _posterior(task).sample((2000,), x[i], seed=11 + i, **fast)
        assert _on_manifold(task.manifold, samples)
        errors.append(float((samples @ x[i]).mean()) - 0.8333)
    # sd(theta . x) = 0.2 under PS(x, 10): 0.0045 per estimate from 2000 independent draws.
    assert max(abs(e) for e in errors) < 0.015
    rot = RotationTask()
    _, xr = rot.sample_joint(1, seed=2)
    samples = _posterior(rot).sample((2000,), xr[0], seed=3, **fast)
    ref = rot.reference_posterior(xr[0], 20_000, seed=4)
    assert (_quat_moment(samples) - _quat_moment(ref)).abs().max() < 0.03


def test_sir_direction_matches_reference_and_reports_ess():
    task = DirectionTask(concentration=10.0)
    _, x = task.sample_joint(1, seed=8)
    post = _posterior(task)
    samples, info = post.sample((2000,), x[0], method="sir", seed=9, return_info=True)
    assert samples.shape == (2000, 3) and _on_manifold(task.manifold, samples)
    assert abs(float((samples @ x[0]).mean()) - 0.8333) < 0.02
    # Prior proposals for PS(x, 10): ESS / M = (2k+1) / (k+1)^2 = 0.17.
    assert 0.1 < info.ess / info.num_proposals < 0.25
    again = post.sample((2000,), x[0], method="sir", seed=9)
    assert torch.equal(samples, again)


def test_sir_low_level():
    # Uniform proposals on S^2 (z = cos of the polar angle is uniform on [-1, 1]) weighted by
    # exp(k z) on the upper half: the target has E[z] = (e^k (k - 1) + 1) / (k (e^k - 1)) and
    # ESS / M = (E w)^2 / E w^2 = (e^k - 1)^2 / (k (e^2k - 1)).
    k, m = 5.0, 20_000
    proposals = Sphere(2).random(m, generator=torch.Generator().manual_seed(0))
    res = sir(
        lambda t: torch.where(t[:, 2] > 0, k * t[:, 2], float("-inf")),
        proposals,
        4000,
        generator=torch.Generator().manual_seed(1),
    )
    assert (res.samples[:, 2] > 0).all()
    mean_z = (math.exp(k) * (k - 1) + 1) / (k * (math.exp(k) - 1))  # 0.807; 0.5 unweighted
    assert abs(float(res.samples[:, 2].mean()) - mean_z) < 0.02  # 5 standard errors
    ess = (math.exp(k) - 1) ** 2 / (k * (math.exp(2 * k) - 1))  # 0.197
    assert res.num_proposals == m and abs(res.ess / m - ess) < 0.02
    for bad in (3.0, 0, True):  # a count, not truncated or taken for 1
        with pytest.raises(ValueError, match="num_samples must be an int >= 1"):
            sir(lambda t: t[:, 2], proposals, bad)
    assert len(sir(lambda t: t[:, 2], proposals, np.int64(3)).samples) == 3
    with pytest.raises(ValueError, match="weight 0"):
        sir(lambda t: torch.full(t.shape[:1], float("-inf")), proposals, 5)


def test_initial_step_sizes_align_quaternion_signs():
    q = Quaternion().random(1, generator=torch.Generator().manual_seed(1)).expand(50, -1).clone()
    q[::2] *= -1  # the same rotation under both signs: no spread at all
    sizes = initial_step_sizes(
        Product(Euclidean(3), Quaternion()), torch.cat([torch.randn(50, 3), q], 1)
    )
    assert sizes[1] == pytest.approx(1e-3)
    assert sizes[0] > 0.1


def test_bad_arguments():
    task = DirectionTask()
    post = _posterior(task)
    x = torch.tensor([0.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="method"):
        post.sample((10,), x, method="nuts")
    with pytest.raises(ValueError, match="method"):
        post.sample((10,), x, method="mcmc", mcmc_method="hmc")
    with pytest.raises(ValueError, match="num_chains"):
        post.sample((10,), x, method="mcmc", num_chains=0)
    with pytest.raises(ValueError, match="init"):
        metropolis(lambda t: t.sum(-1), Sphere(2), torch.ones(4, 4), 10)
    with pytest.raises(ValueError, match="step_size"):
        metropolis(lambda t: t.sum(-1), Sphere(2), Sphere(2).random(4), 10, step_size=[0.1, 0.2])
    with pytest.raises(ValueError, match="finite"):
        metropolis(
            lambda t: torch.full(t.shape[:1], float("-inf")), Sphere(2), Sphere(2).random(4), 10
        )
    # A zero or NaN step would return the starts unmoved, chains off the sphere never reach it.
    start = Sphere(2).random(4)
    for step in (0.0, -0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="step_size values must be finite and > 0"):
            metropolis(lambda t: t.sum(-1), Sphere(2), start, 10, step_size=step)
    with pytest.raises(ValueError, match="target_acceptance"):
        metropolis(lambda t: t.sum(-1), Sphere(2), start, 10, target_acceptance=1.5)
    with pytest.raises(ValueError, match="init must hold unit vectors"):
        metropolis(lambda t: t.sum(-1), Sphere(2), 2.0 * start, 10)
