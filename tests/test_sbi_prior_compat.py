"""The manifold priors work as priors of the `sbi` package (process_prior, NRE_A training)."""

import math

import pytest
import torch
from sbi.inference import NRE_A
from sbi.utils import BoxUniform, process_prior
from sbi.utils.sbiutils import within_support

from sbi_manifold.distributions import (
    HypersphericalUniform,
    PowerSpherical,
    PowerSphericalMixture,
    ProductDistribution,
    UniformBox,
)
from sbi_manifold.manifolds import Euclidean, Product, Quaternion


def _orientation_prior() -> PowerSphericalMixture:
    locs = torch.nn.functional.normalize(torch.randn(20, 4), dim=-1)
    return PowerSphericalMixture(locs, 8.0, antipodal=True)


@pytest.mark.parametrize("box", ["UniformBox", "BoxUniform"])
def test_process_prior_accepts_product_prior(box: str) -> None:
    make = UniformBox if box == "UniformBox" else BoxUniform
    prior = ProductDistribution([make(-torch.ones(3), torch.ones(3)), _orientation_prior()])
    assert prior.manifold == Product(Euclidean(3), Quaternion())
    processed, numel, returns_numpy = process_prior(prior)
    assert numel == 7 and not returns_numpy
    theta = processed.sample((50,))
    assert theta.shape == (50, 7) and theta.dtype == torch.float32
    assert torch.isfinite(processed.log_prob(theta)).all()
    assert within_support(processed, theta).all()
    prior.manifold.check(theta)


def test_nre_a_trains_with_the_product_prior() -> None:
    prior = ProductDistribution([UniformBox(-torch.ones(3), torch.ones(3)), _orientation_prior()])
    theta = prior.sample((400,))
    # A tiny simulator: noisy position and a sign-invariant function of the quaternion.
    q = theta[:, 3:]
    x = torch.cat([theta[:, :3], q * torch.sign(q[:, :1])], -1) + 0.1 * torch.randn(400, 7)
    inference = NRE_A(prior=prior, show_progress_bars=False)
    estimator = inference.append_simulations(theta, x).train(
        max_num_epochs=3, training_batch_size=100, show_train_summary=False
    )
    assert inference._summary["epochs_trained"][-1] >= 3
    assert all(torch.isfinite(torch.tensor(inference._summary["training_loss"])))
    log_ratio = estimator.unnormalized_log_ratio(theta[:10], x[:10])
    assert torch.isfinite(log_ratio).all()


def test_process_prior_turns_validation_off_but_off_manifold_points_get_no_density() -> None:
    """sbi's process_prior switches point checks off on the prior it is given, so that points
    outside the support can be evaluated: they then have log density -inf (zero density),
    never the number the formula gives off the sphere, and their gradient is zero."""
    torch.manual_seed(0)
    mixture = _orientation_prior()
    prior = ProductDistribution([UniformBox(-torch.ones(3), torch.ones(3)), mixture])
    uniform, single = HypersphericalUniform(3), PowerSpherical(torch.tensor([0.0, 0.0, 1.0]), 5.0)
    good = prior.sample((4,))
    before = prior.log_prob(good)
    off = good.clone()
    off[0, 3:] *= 2.0  # a quaternion of norm 2
    off[1, 3] = float("nan")
    off[2, 0] = 5.0  # out of the box
    with pytest.raises(ValueError, match="within the support"):
        prior.log_prob(off)
    for dist in (prior, mixture, uniform, single):
        process_prior(dist)
        assert not dist._validate_args
    state = torch.get_rng_state()
    theta = off.clone().requires_grad_(True)
    lp = prior.log_prob(theta)
    assert torch.equal(torch.get_rng_state(), state)  # the point of the support: a forked draw
    assert lp[:3].tolist() == [-math.inf] * 3 and torch.equal(lp[3], before[3])
    (grad,) = torch.autograd.grad(lp[3], theta)
    assert torch.isfinite(grad).all() and torch.equal(grad[:3], torch.zeros(3, 7))
    assert mixture.log_prob(off[:2, 3:]).tolist() == [-math.inf] * 2
    for dist in (uniform, single):
        lp = dist.log_prob(torch.tensor([[0.0, 0.0, 3.0], [0.0, 0.0, 1.0]]))
        assert lp[0] == -math.inf and torch.isfinite(lp[1])
