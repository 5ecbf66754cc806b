"""EnsembleRatioEstimator: exactly the log-mean-exp of its members, stably."""

import math

import pytest
import torch

from sbi_manifold.inference import EnsembleRatioEstimator, RatioEstimator
from sbi_manifold.manifolds import Euclidean, Product, Quaternion, Sphere
from sbi_manifold.nn import RatioNetwork


class ConstantRatio(RatioEstimator):
    """log r = value for every input (to test extreme logits)."""

    def __init__(self, value: float) -> None:
        super().__init__(Sphere(2), (3,), embedding_dim=1)
        self.value = value

    def embed(self, x, context=None):
        return torch.zeros(*x.shape[:-1], 1)

    def log_ratio_from_embedding(self, theta, embedding):
        shape = torch.broadcast_shapes(theta.shape[:-1], embedding.shape[:-1])
        return torch.full(shape, self.value)


def members(n: int = 3, context: bool = True) -> list[RatioNetwork]:
    manifold = Product(Euclidean(3), Quaternion())
    out = []
    for i in range(n):
        torch.manual_seed(i)
        out.append(RatioNetwork(manifold, (5,), (2,) if context else None, hidden_features=16))
    return out


def test_ensemble_equals_log_mean_exp_of_members():
    ests = members(3)
    ensemble = EnsembleRatioEstimator(ests)
    manifold = ests[0].manifold
    theta, x, c = manifold.random(40), torch.randn(40, 5), torch.randn(40, 2)
    stacked = torch.stack([e(theta, x, c) for e in ests])
    expected = torch.log(torch.exp(stacked.double()).mean(0)).float()
    torch.testing.assert_close(ensemble(theta, x, c), expected, rtol=0, atol=1e-6)
    torch.testing.assert_close(ensemble.member_log_ratios(theta, x, c), stacked)
    # the embedding split: one x for many theta
    emb = ensemble.embed(x[:1], c[:1])
    assert emb.shape == (1, sum(e.embedding_dim for e in ests))
    torch.testing.assert_close(
        ensemble.log_ratio_from_embedding(theta, emb), ensemble(theta, x[:1], c[:1]).expand(40)
    )


def test_single_member_ensemble_is_the_member():
    (est,) = members(1, context=False)
    theta, x = est.manifold.random(10), torch.randn(10, 5)
    torch.testing.assert_close(EnsembleRatioEstimator([est])(theta, x), est(theta, x))


def test_ensemble_is_stable_for_extreme_logits():
    ensemble = EnsembleRatioEstimator([ConstantRatio(1000.0), ConstantRatio(-1000.0)])
    out = ensemble(Sphere(2).random(4), torch.zeros(4, 3))
    torch.testing.assert_close(out, torch.full((4,), 1000.0 - math.log(2)))
    low = EnsembleRatioEstimator([ConstantRatio(-2000.0), ConstantRatio(-2000.0)])
    out = low(Sphere(2).random(4), torch.zeros(4, 3))
    torch.testing.assert_close(out, torch.full((4,), -2000.0))


def test_ensemble_is_differentiable_in_theta():
    ensemble = EnsembleRatioEstimator(members(2))
    theta = ensemble.manifold.random(8).requires_grad_(True)
    out = ensemble(theta, torch.randn(8, 5), torch.randn(8, 2))
    (grad,) = torch.autograd.grad(out.sum(), theta)
    assert torch.isfinite(grad).all()


def test_ensemble_rejects_bad_members():
    with pytest.raises(ValueError, match="at least one"):
        EnsembleRatioEstimator([])
    with pytest.raises(ValueError, match="not a RatioEstimator"):
        EnsembleRatioEstimator([torch.nn.Linear(2, 1)])
    with pytest.raises(ValueError, match="estimators\\[1\\]"):
        EnsembleRatioEstimator([members(1)[0], ConstantRatio(0.0)])
    torch.manual_seed(0)
    on_r7 = RatioNetwork(Euclidean(7), (5,), (2,), hidden_features=16)  # D = 7, another manifold
    with pytest.raises(ValueError, match=r"estimators\[1\] is on Euclidean\(7\)"):
        EnsembleRatioEstimator([members(1)[0], on_r7])
    ensemble = EnsembleRatioEstimator(members(2))
    with pytest.raises(ValueError, match="embedding must have last dimension"):
        ensemble.log_ratio_from_embedding(ensemble.manifold.random(3), torch.zeros(3, 2))
