"""Batched posterior methods agree with the per-observation ones and with closed forms;
device= is honoured end to end (CPU here, a GPU wherever one is available)."""

import pytest
import torch
from torch import nn

from sbi_manifold.distributions import HypersphericalUniform, ProductDistribution, UniformBox
from sbi_manifold.inference import ManifoldNRE, ManifoldPosterior
from sbi_manifold.inference.checkpoint import load_estimator, save_estimator
from sbi_manifold.manifolds import Euclidean, Product, Quaternion
from simulators.toy import DirectionTask, RotationTask
from simulators.toy.exact import ExactRatioEstimator

torch.set_num_threads(1)

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


@pytest.fixture(scope="module")
def informative():
    return DirectionTask(concentration=8.0, prior_mean=(0.0, 0.0, 1.0), prior_concentration=5.0)


def test_log_prob_batched_equals_the_loop(informative):
    post = ManifoldPosterior(ExactRatioEstimator(informative), informative.prior)
    _, x = informative.sample_joint(6, seed=0)
    theta = informative.prior.sample((4, 2, 6))
    batched = post.log_prob_batched(theta, x)
    assert batched.shape == (4, 2, 6)
    for b in range(6):
        torch.testing.assert_close(batched[..., b], post.log_prob(theta[..., b, :], x[b]))
    ratio = post.log_prob_batched(theta, x, prior=False)
    torch.testing.assert_close(batched - ratio, informative.prior.log_prob(theta))


def test_map_batched_lands_on_the_closed_form_modes(informative):
    post = ManifoldPosterior(ExactRatioEstimator(informative), informative.prior)
    _, x = informative.sample_joint(5, seed=1)
    est = post.map_batched(x, seed=0)
    assert est.shape == (5, 3)
    for b in range(5):
        assert float(informative.manifold.dist(est[b], informative.posterior_mode(x[b]))) < 0.01
    rotation = RotationTask()
    rpost = ManifoldPosterior(ExactRatioEstimator(rotation), rotation.prior)
    _, xr = rotation.sample_joint(3, seed=2)
    result = rpost.map_batched(xr, seed=0, return_result=True)
    assert result.points.shape == (3, 10, 4) and result.history.shape == (3, 301)
    for b in range(3):
        assert float(Quaternion().dist(result.point[b], rotation.posterior_mode(xr[b]))) < 0.01


class BoxRatio(nn.Module):
    """log r = -|p - x|^2 / 0.5 on R^2 x S^3; the context only sets the prior's box."""

    def forward(self, theta, x, context=None):
        return -((theta[:, :2] - x) ** 2).sum(-1) / 0.5


def test_map_batched_projects_onto_each_context_box():
    def prior(context):
        box = UniformBox(context - 0.5, context + 0.5)
        return ProductDistribution([box, HypersphericalUniform(4).expand(context.shape[:1])])

    post = ManifoldPosterior(BoxRatio(), prior, Product(Euclidean(2), Quaternion()))
    x = torch.tensor([[2.0, 0.3], [2.0, 0.3], [0.1, -0.2]])
    contexts = torch.tensor([[0.0, 0.0], [1.0, 0.6], [0.0, 0.0]])
    est = post.map_batched(x, contexts, seed=0)
    expected = torch.minimum(torch.maximum(x, contexts - 0.5), contexts + 0.5)
    assert (est[:, :2] - expected).abs().max() < 1e-3
    samples = post.sample_batched((50,), x, contexts, seed=0)
    assert samples.shape == (50, 3, 6)
    assert ((samples[..., :2] - contexts).abs() <= 0.5 + 1e-6).all()  # inside each own box


def test_sample_batched_matches_the_reference_posteriors(informative):
    post = ManifoldPosterior(ExactRatioEstimator(informative), informative.prior)
    _, x = informative.sample_joint(4, seed=3)
    samples = post.sample_batched((2000,), x, seed=0)
    assert samples.shape == (2000, 4, 3)
    informative.manifold.check(samples.reshape(-1, 3), atol=1e-5)
    for b in range(4):
        ref = informative.reference_posterior(x[b], 4000, seed=b)
        assert (samples[:, b].mean(0) - ref.mean(0)).abs().max() < 0.05
    again = post.sample_batched((2000,), x, seed=0)
    assert torch.equal(samples, again)


@pytest.mark.parametrize("device", DEVICES)
def test_device_end_to_end(device, tmp_path):
    task = DirectionTask(concentration=5.0)
    theta, x = task.sample_joint(400, seed=0)
    trainer = ManifoldNRE(task.prior, task.manifold, {"hidden_features": 16}, device=device)
    est = trainer.append_simulations(theta, x).train(max_epochs=2)
    assert next(est.parameters()).device.type == device
    post = trainer.build_posterior()
    xo = x[0]
    for value in (
        post.map(xo, num_iter=20, seed=0),
        post.sample((30,), xo, seed=0),
        post.sample((30,), xo, method="mcmc", warmup=20, seed=0),
        post.map_batched(x[:3], num_iter=20, seed=0),
        post.sample_batched((10,), x[:3], seed=0),
        post.log_prob(theta[:5], xo),
    ):
        assert value.device.type == device
    save_estimator(est, tmp_path / "est.pt")
    for target in DEVICES:
        loaded = load_estimator(tmp_path / "est.pt", device=target)
        assert next(loaded.parameters()).device.type == target
        moved = ManifoldPosterior(loaded, task.prior, device=target)
        torch.testing.assert_close(
            moved.log_prob(theta[:5], xo).cpu(), post.log_prob(theta[:5], xo).cpu()
        )
