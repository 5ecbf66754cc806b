"""pyro's spherical distributions as priors: alone and as factors of ProductDistribution,
through ManifoldNRE to a posterior whose MAP and samples match closed forms."""

import math

import pyro.distributions as pdist
import pytest
import torch

from sbi_manifold.distributions import ProductDistribution, UniformBox, manifold_of
from sbi_manifold.inference import ManifoldNRE, ManifoldPosterior
from sbi_manifold.manifolds import Euclidean, Product, Sphere
from simulators.toy import DirectionTask
from simulators.toy.exact import ExactRatioEstimator

torch.set_num_threads(1)


def _fibonacci_sphere(n: int) -> torch.Tensor:
    """n nearly uniform points on S^2 (a dense grid for closed-form modes)."""
    i = torch.arange(n, dtype=torch.float64) + 0.5
    z = 1 - 2 * i / n
    phi = math.pi * (1 + 5**0.5) * i
    r = torch.sqrt(1 - z * z)
    return torch.stack([r * torch.cos(phi), r * torch.sin(phi), z], -1)


@pytest.fixture(scope="module")
def prior():
    return pdist.ProjectedNormal(torch.tensor([0.0, 2.0, 2.0]))


def test_projected_normal_is_recognised_on_the_sphere(prior):
    assert manifold_of(prior) == Sphere(2)
    joint = ProductDistribution([UniformBox(-torch.ones(2), torch.ones(2)), prior])
    assert joint.manifold == Product(Euclidean(2), Sphere(2))
    samples = joint.sample((100,))
    joint.manifold.check(samples)
    torch.testing.assert_close(
        joint.log_prob(samples), prior.log_prob(samples[:, 2:]) - math.log(4.0)
    )
    with pytest.raises(ValueError, match="support"):
        joint.log_prob(torch.cat([samples[:, :2], 2.0 * samples[:, 2:]], -1))


def test_map_with_a_pyro_prior_is_the_grid_mode(prior):
    task = DirectionTask(concentration=6.0)
    post = ManifoldPosterior(ExactRatioEstimator(task), prior, Sphere(2))
    x = torch.tensor([1.0, 0.0, 0.0])
    grid = _fibonacci_sphere(200_000)
    log_post = task.log_likelihood(grid, x.double()) + prior.log_prob(grid.float()).double()
    mode = grid[torch.argmax(log_post)].float()
    est = post.map(x, seed=0)
    assert float(Sphere(2).dist(est, mode)) < 0.01  # the grid spacing is about 0.008 rad
    mle = post.map(x, prior=False, seed=0)
    assert float(Sphere(2).dist(mle, x)) < 0.01
    # Importance-resampled samples against the grid's posterior mean.
    weights = torch.softmax(log_post, 0)
    mean = (weights[:, None] * grid).sum(0).float()
    samples = post.sample((4000,), x, seed=0)
    assert (samples.mean(0) - mean).abs().max() < 0.03


def test_manifold_nre_trains_with_a_pyro_factor(prior):
    torch.manual_seed(0)
    joint = ProductDistribution([UniformBox(-torch.ones(1), torch.ones(1)), prior])
    manifold = Product(Euclidean(1), Sphere(2))
    theta = joint.sample((2000,))
    # x = (offset + noise, direction + noise): both factors are identifiable.
    x = theta + 0.1 * torch.randn_like(theta)
    trainer = ManifoldNRE(joint, manifold, {"hidden_features": 32})
    trainer.append_simulations(theta, x).train(max_epochs=60, batch_size=128)
    post = trainer.build_posterior()
    xo = torch.tensor([0.3, 0.0, 0.6, 0.8])
    est = post.map(xo, seed=0)
    manifold.check(est[None], atol=1e-6)
    assert abs(float(est[0]) - 0.3) < 0.1
    assert float(Sphere(2).dist(est[1:], torch.tensor([0.0, 0.6, 0.8]))) < 0.3
    samples = post.sample((200,), xo, seed=0)
    assert torch.isfinite(joint.log_prob(samples)).all()
