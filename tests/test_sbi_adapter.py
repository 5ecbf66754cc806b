"""An sbi NRE_A / BNRE estimator used through this library's estimator protocol."""

import pytest
import torch
from sbi.inference import BNRE, NRE_A

from sbi_manifold.distributions import HypersphericalUniform
from sbi_manifold.inference import EnsembleRatioEstimator
from sbi_manifold.inference.sbi_adapter import SBIRatioEstimator
from sbi_manifold.manifolds import Sphere

pytestmark = pytest.mark.filterwarnings("ignore:Maximum number of epochs")


def simulations(n: int = 300):
    torch.manual_seed(0)
    theta = HypersphericalUniform(3).sample((n,))
    x = theta + 0.3 * torch.randn(n, 3)
    return theta, x


def to_angles(theta: torch.Tensor) -> torch.Tensor:
    """S^2 -> (polar, azimuth), the Euclidean parameterisation sbi is often given."""
    polar = torch.acos(theta[..., 2].clamp(-1, 1))
    azimuth = torch.atan2(theta[..., 1], theta[..., 0])
    return torch.stack([polar, azimuth], dim=-1)


@pytest.mark.parametrize("method", [NRE_A, BNRE])
def test_adapter_returns_sbis_log_ratios(method):
    theta, x = simulations()
    trainer = method(show_progress_bars=False, classifier="mlp")
    sbi_est = trainer.append_simulations(theta, x).train(max_num_epochs=3)
    sbi_est.eval()
    est = SBIRatioEstimator(sbi_est, Sphere(2))
    with torch.no_grad():
        expected = sbi_est.unnormalized_log_ratio(theta[:50], x[:50])
        torch.testing.assert_close(est(theta[:50], x[:50]), expected, rtol=0, atol=1e-6)
        # one embedding of x reused for many theta
        many = est.log_ratio_from_embedding(theta, est.embed(x[:1]))
        reference = sbi_est.unnormalized_log_ratio(theta, x[:1].expand(300, 3))
        torch.testing.assert_close(many, reference, rtol=0, atol=1e-6)
    theta_g = theta[:5].clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(est(theta_g, x[:5]).sum(), theta_g)
    assert torch.isfinite(grad).all()
    # an adapted estimator is a member like any other
    ensemble = EnsembleRatioEstimator([est, est])
    with torch.no_grad():
        torch.testing.assert_close(ensemble(theta[:50], x[:50]), expected, rtol=0, atol=1e-5)


def test_adapter_with_theta_transform():
    theta, x = simulations()
    sbi_est = (
        NRE_A(show_progress_bars=False, classifier="resnet")
        .append_simulations(to_angles(theta), x)
        .train(max_num_epochs=2)
    )
    sbi_est.eval()
    with pytest.raises(ValueError, match="theta_transform"):
        SBIRatioEstimator(sbi_est, Sphere(2))
    est = SBIRatioEstimator(sbi_est, Sphere(2), theta_transform=to_angles)
    with torch.no_grad():
        expected = sbi_est.unnormalized_log_ratio(to_angles(theta[:40]), x[:40])
        torch.testing.assert_close(est(theta[:40], x[:40]), expected, rtol=0, atol=1e-6)


def test_adapter_rejects_context_and_foreign_modules():
    theta, x = simulations(100)
    sbi_est = (
        NRE_A(show_progress_bars=False, classifier="linear")
        .append_simulations(theta, x)
        .train(max_num_epochs=1)
    )
    est = SBIRatioEstimator(sbi_est, Sphere(2))
    with pytest.raises(ValueError, match="context"):
        est(theta, x, torch.zeros(100, 1))
    with pytest.raises(ValueError, match="sbi RatioEstimator"):
        SBIRatioEstimator(torch.nn.Linear(3, 1), Sphere(2))


def test_adapted_estimator_checkpoint_round_trip(tmp_path):
    from sbi_manifold.inference.checkpoint import load_estimator, save_estimator

    theta, x = simulations(100)
    sbi_est = (
        NRE_A(show_progress_bars=False, classifier="mlp")
        .append_simulations(theta, x)
        .train(max_num_epochs=1)
    )
    est = SBIRatioEstimator(sbi_est, Sphere(2)).eval()
    save_estimator(est, tmp_path / "sbi.pt")
    with pytest.raises(ValueError, match="template"):
        load_estimator(tmp_path / "sbi.pt")
    fresh = (
        NRE_A(show_progress_bars=False, classifier="mlp")
        .append_simulations(theta, x)
        .train(max_num_epochs=1)
    )
    loaded = load_estimator(tmp_path / "sbi.pt", template=SBIRatioEstimator(fresh, Sphere(2)))
    with torch.no_grad():
        torch.testing.assert_close(loaded(theta, x), est(theta, x), rtol=0, atol=0)
