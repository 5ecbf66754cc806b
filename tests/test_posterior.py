"""ManifoldPosterior: densities, default x, conditional priors, shapes, errors, one trained run."""

import pytest
import torch
from torch import nn

from sbi_manifold.distributions import (
    HypersphericalUniform,
    PowerSpherical,
    PowerSphericalMixture,
    ProductDistribution,
    UniformBox,
)
from sbi_manifold.inference import ManifoldNRE, ManifoldPosterior
from sbi_manifold.manifolds import Euclidean, Product, Quaternion, Sphere
from simulators.toy import DirectionTask, PoseTask
from simulators.toy.exact import ExactRatioEstimator

torch.set_num_threads(1)


class ContextRatio(ExactRatioEstimator):
    """The exact direction ratio, with a (3,) context it ignores (the context sets the prior)."""

    def __init__(self, task):
        super().__init__(task)
        self.context_shape = (3,)

    def embed(self, x, context=None):
        self.check_context(context)
        return x.reshape(*x.shape[:-1], 3) + 0.0 * context


class PlainRatio(nn.Module):
    """Only forward(theta, x, context): the posterior must fall back to full calls."""

    def __init__(self, task):
        super().__init__()
        self.task = task

    def forward(self, theta, x, context=None):
        return self.task.log_likelihood(theta, x)


def test_log_prob_is_log_likelihood_plus_log_prior():
    task = PoseTask()
    theta, x = task.sample_joint(6, seed=0)
    post = ManifoldPosterior(ExactRatioEstimator(task), task.prior)
    lp = post.log_prob(theta, x[0])
    expected = task.log_likelihood(theta, x[0]) + task.prior.log_prob(theta)
    assert lp.shape == (6,) and torch.allclose(lp, expected, atol=1e-4)
    assert post.log_prob(theta.reshape(2, 3, 7), x[0]).shape == (2, 3)
    assert torch.allclose(post.log_ratio(theta, x[0]), task.log_likelihood(theta, x[0]))
    outside = theta.clone()
    outside[0, 0] = 5.0  # outside the position box: density 0
    assert post.log_prob(outside, x[0])[0] == float("-inf")
    state = torch.get_rng_state()  # a density draws nothing from the caller's stream
    post.log_prob(outside, x[0])
    assert torch.equal(torch.get_rng_state(), state)


def test_default_x_and_batched_x():
    task = DirectionTask()
    theta, x = task.sample_joint(4, seed=1)
    post = ManifoldPosterior(ExactRatioEstimator(task), task.prior)
    with pytest.raises(ValueError, match="default x"):
        post.log_prob(theta)
    assert post.set_default_x(x[0]) is post
    assert torch.allclose(post.log_prob(theta), post.log_prob(theta, x[0:1]))
    assert post.sample((5,), seed=0).shape == (5, 3)
    assert float(post.manifold.dist(post.map(num_iter=100, seed=0), x[0] / x[0].norm())) < 0.01
    with pytest.raises(ValueError, match="one observation"):
        post.log_prob(theta, x)  # four observations at once
    with pytest.raises(ValueError, match="theta"):
        post.log_prob(torch.ones(4, 2), x[0])


def test_conditional_prior_sets_the_map():
    task = DirectionTask(concentration=8.0)
    mu = torch.tensor([0.0, 0.0, 1.0])

    def prior(context):
        return PowerSpherical(context, torch.full((context.shape[0],), 20.0))

    post = ManifoldPosterior(ContextRatio(task), prior, task.manifold)
    x = torch.tensor([1.0, 0.0, 0.0])
    reference = DirectionTask(concentration=8.0, prior_mean=mu.tolist(), prior_concentration=20.0)
    est = post.map(x, context=mu, seed=0)
    assert float(task.manifold.dist(est, reference.posterior_mode(x))) < 0.01
    samples = post.sample((1000,), x, context=mu, seed=0)
    ref = reference.reference_posterior(x, 4000, seed=0)
    assert (samples.mean(0) - ref.mean(0)).abs().max() < 0.05
    assert torch.isfinite(post.prior_at(mu).log_prob(samples)).all()
    with pytest.raises(ValueError, match="context"):
        post.map(x)


class BoxContextRatio(nn.Module):
    """log r = -|p - x_p|^2 / 2 s^2 + 4 (q . x_q)^2 on R^2 x S^3; the context only sets the box."""

    def forward(self, theta, x, context=None):
        p, q = theta[:, :2], theta[:, 2:]
        return -((p - x[:, :2]) ** 2).sum(-1) / 0.5 + 4.0 * (q * x[:, 2:]).sum(-1) ** 2


def test_map_and_mle_project_onto_the_box_of_the_context():
    # Conditional prior p(theta | c) = U([c - 0.5, c + 0.5]) x U(S^3): the likelihood peaks at
    # p = (2, 0.3) outside every box, so the MAP and the MLE (over the prior's support) are the
    # projection of (2, 0.3) onto the box of the context given, and q = +-x_q.
    def prior(context):
        half = torch.full_like(context, 0.5)
        box = UniformBox(context - half, context + half)
        return ProductDistribution([box, HypersphericalUniform(4).expand(context.shape[:1])])

    manifold = Product(Euclidean(2), Quaternion())
    post = ManifoldPosterior(BoxContextRatio(), prior, manifold)
    q = torch.tensor([0.5, 0.5, -0.5, 0.5])
    x = torch.cat([torch.tensor([2.0, 0.3]), q])
    for context in (torch.tensor([0.0, 0.0]), torch.tensor([1.0, 0.6])):
        expected = torch.minimum(torch.maximum(x[:2], context - 0.5), context + 0.5)
        for use_prior in (True, False):
            est = post.map(x, context=context, prior=use_prior, seed=0)
            assert (est[:2] - expected).abs().max() < 1e-3
            assert float(Quaternion().dist(est[2:], q)) < 0.01
            assert torch.isfinite(post.prior_at(context).log_prob(est))
            manifold.check(est[None], atol=1e-6)


def test_estimator_without_embed():
    task = DirectionTask()
    post = ManifoldPosterior(PlainRatio(task), task.prior, task.manifold)
    x = torch.tensor([0.0, 1.0, 0.0])
    assert float(task.manifold.dist(post.map(x, num_iter=100, seed=0), x)) < 0.01
    samples = post.sample((2, 50), x, seed=0, method="mcmc", warmup=50, num_chains=10)
    assert samples.shape == (2, 50, 3)


def test_sample_shapes_seeds_and_manifold():
    task = PoseTask()
    _, x = task.sample_joint(1, seed=2)
    post = ManifoldPosterior(ExactRatioEstimator(task), task.prior)
    a = post.sample((3, 4), x[0], method="mcmc", seed=5, warmup=50)
    b = post.sample((3, 4), x[0], method="mcmc", seed=5, warmup=50)
    assert a.shape == (3, 4, 7) and torch.equal(a, b)
    task.manifold.check(a.reshape(-1, 7), atol=1e-6)
    assert post.sample(7, x[0]).shape == (7, 7)


def test_constructor_errors():
    task = DirectionTask()
    est = ExactRatioEstimator(task)
    with pytest.raises(ValueError, match="estimator"):
        ManifoldPosterior(lambda t, x: t, task.prior)
    with pytest.raises(ValueError, match="prior"):
        ManifoldPosterior(est, "uniform")
    with pytest.raises(ValueError, match="event_shape"):
        ManifoldPosterior(est, PowerSpherical(torch.tensor([1.0, 0, 0, 0]), torch.tensor(1.0)))
    with pytest.raises(ValueError, match="manifold"):
        ManifoldPosterior(PlainRatio(task), task.prior)
    assert "Sphere(2)" in repr(ManifoldPosterior(est, task.prior, Sphere(2)))


def test_end_to_end_training_on_the_direction_task():
    """The one trained run: 3000 simulations, a small network, MAP and SIR close to exact."""
    task = DirectionTask(concentration=10.0)
    theta, x = task.sample_joint(3000, seed=0)
    trainer = ManifoldNRE(task.prior, task.manifold)
    trainer.append_simulations(theta, x).train(max_epochs=15, seed=0)
    post = trainer.build_posterior()
    _, x_test = task.sample_joint(3, seed=1)
    for xo in x_test:
        mode = task.posterior_mode(xo)
        assert float(task.manifold.dist(post.map(xo, num_iter=150, seed=0), mode)) < 0.25
        samples = post.sample((500,), xo, seed=0)
        # Exact E[theta . x] = 0.833 for PS(x, 10).
        assert abs(float((samples @ mode).mean()) - 0.833) < 0.1


def test_a_float64_mixture_prior_trains_scores_and_maps():
    """A float64 prior under a float32 estimator: log_prob and the MAP promote, as torch does."""
    torch.manual_seed(0)
    locs = torch.eye(3, dtype=torch.float64)
    prior = PowerSphericalMixture(locs, torch.tensor(4.0, dtype=torch.float64))
    theta = prior.sample((400,))
    x = PowerSpherical(theta.float(), torch.tensor(20.0)).sample()
    inference = ManifoldNRE(prior, Sphere(2))
    inference.append_simulations(theta, x).train(max_epochs=2)
    posterior = inference.build_posterior()
    lp = posterior.log_prob(theta[:3], x[0])
    assert lp.dtype == torch.float64 and torch.isfinite(lp).all()
    assert torch.allclose(prior.log_prob(theta[:3].float()), prior.log_prob(theta[:3]), atol=1e-5)
    h = posterior.map(x[0], num_init_samples=32, num_iter=5)
    assert h.shape == (3,) and abs(float(h.norm()) - 1.0) < 1e-5
