"""The folded first layer (sbi_manifold.folding): the same log ratio and theta-gradient as the
network's own forward pass, for every feature map, and the plain path where it cannot fold."""

import pytest
import torch

from sbi_manifold.distributions import HypersphericalUniform, ProductDistribution, UniformBox
from sbi_manifold.folding import FoldedRatio, fold_features
from sbi_manifold.inference import EnsembleRatioEstimator, ManifoldPosterior
from sbi_manifold.manifolds import Euclidean, Product, Quaternion, Sphere
from sbi_manifold.nn import ParameterFeatures, RatioNetwork

CASES = [
    (Product([Euclidean(3), Quaternion()]), "outer", "zscore"),
    (Product([Euclidean(3), Quaternion()]), "rotation", "box"),
    (Product([Sphere(2), Euclidean(2), Quaternion()]), "outer", "none"),
    (Quaternion(), "rotation", "zscore"),
    (Sphere(3), "outer", "zscore"),
]


def _network(manifold, quaternion, euclidean, seed=0):
    torch.manual_seed(seed)
    theta = manifold.random(200) * 3.0 + 0.5  # z-scoring with statistics away from 0 and 1
    n_eu = sum(f.D for f in getattr(manifold, "factors", [manifold]) if isinstance(f, Euclidean))
    bounds = (-2 * torch.ones(n_eu), torch.linspace(1, 3, n_eu)) if euclidean == "box" else None
    features = ParameterFeatures(manifold, theta, quaternion, euclidean, bounds=bounds)
    return RatioNetwork(manifold, (5,), theta_features=features, hidden_features=32)


@pytest.mark.parametrize("manifold,quaternion,euclidean", CASES)
def test_folded_head_matches_the_network(manifold, quaternion, euclidean):
    net = _network(manifold, quaternion, euclidean)
    emb = net.embed(torch.randn(3, 5))  # (3, E) against theta (7, 3, D): broadcast to (7, 3)
    fn = net.log_ratio_given(emb)
    assert isinstance(fn, FoldedRatio)
    theta = manifold.projx(torch.randn(7, 3, manifold.D)).requires_grad_(True)
    plain = net.log_ratio_from_embedding(theta, emb)
    folded = fn(theta)
    assert folded.shape == plain.shape == (7, 3)
    torch.testing.assert_close(folded, plain, rtol=1e-5, atol=1e-5)
    (g_plain,) = torch.autograd.grad(plain.sum(), theta)
    (g_folded,) = torch.autograd.grad(folded.sum(), theta)
    torch.testing.assert_close(g_folded, g_plain, rtol=1e-4, atol=1e-5)
    # Two-dimensional theta (the MAP's matrix of starts) against one embedding row.
    flat = theta.detach()[:, 0]
    torch.testing.assert_close(
        net.log_ratio_given(emb[:1])(flat), net.log_ratio_from_embedding(flat, emb[:1])
    )


def test_fold_reads_the_weights_and_statistics_at_call_time():
    """A state dict loaded after one fold is used by the next (nothing stale is cached)."""
    manifold = Product([Euclidean(3), Quaternion()])
    net, other = _network(manifold, "outer", "zscore"), _network(manifold, "outer", "zscore", 1)
    emb = net.embed(torch.randn(1, 5))
    theta = manifold.random(4)
    before = net.log_ratio_given(emb)(theta)
    net.load_state_dict(other.state_dict())
    after = net.log_ratio_given(emb)(theta)
    assert not torch.allclose(before, after)
    torch.testing.assert_close(after, other.log_ratio_from_embedding(theta, emb))


class _SineFeatures(ParameterFeatures):
    """Features not affine in the lifts: they cannot be folded."""

    def forward(self, theta):
        return torch.sin(super().forward(theta))


def test_features_that_cannot_fold_and_the_bilinear_term_use_the_plain_path():
    manifold = Product([Euclidean(3), Quaternion()])
    sine = RatioNetwork(manifold, (5,), theta_features=_SineFeatures(manifold))
    assert fold_features(sine.theta_features) is None
    bilinear = RatioNetwork(manifold, (5,), bilinear=True)
    torch.nn.init.normal_(bilinear.bilinear.weight)
    theta = manifold.random(6)
    for net in (sine, bilinear):
        emb = net.embed(torch.randn(1, 5))
        fn = net.log_ratio_given(emb)
        assert not isinstance(fn, FoldedRatio)
        torch.testing.assert_close(fn(theta), net.log_ratio_from_embedding(theta, emb))


def test_folded_head_rejects_bad_shapes_by_name():
    manifold = Product([Euclidean(3), Quaternion()])
    net = _network(manifold, "outer", "zscore")
    fn = net.log_ratio_given(net.embed(torch.randn(3, 5)))
    with pytest.raises(ValueError, match=r"theta must have shape \(\*batch, 7\)"):
        fn(torch.randn(4, 6))
    with pytest.raises(ValueError, match="do not broadcast"):
        fn(manifold.random(4))
    with pytest.raises(ValueError, match="embedding must have shape"):
        net.log_ratio_given(torch.randn(3, 4))


def test_ensemble_and_posterior_use_the_folded_members():
    manifold = Product([Euclidean(3), Quaternion()])
    members = [_network(manifold, "outer", "zscore", seed) for seed in range(3)]
    theta = manifold.random(9)
    for combine in ("ratio", "log_ratio"):
        ens = EnsembleRatioEstimator(members, combine=combine)
        emb = ens.embed(torch.randn(1, 5))
        torch.testing.assert_close(
            ens.log_ratio_given(emb)(theta), ens.log_ratio_from_embedding(theta, emb)
        )
    prior = ProductDistribution(
        [UniformBox(-torch.ones(3), torch.ones(3)), HypersphericalUniform(4)], manifold
    )
    x = torch.randn(5)
    inside = prior.sample((9,))
    potential = ManifoldPosterior(members[0], prior).potential(x)
    expected = members[0](inside, x[None]) + prior.log_prob(inside)
    torch.testing.assert_close(potential(inside), expected)
