"""Bad input raises early with an error naming the problem, instead of a wrong answer."""

import pytest
import torch

from sbi_manifold.diagnostics import expected_coverage
from sbi_manifold.distributions import HypersphericalUniform, PowerSpherical, UniformBox
from sbi_manifold.inference import ManifoldNRE, ManifoldPosterior
from sbi_manifold.inference.checkpoint import load_estimator, save_estimator
from sbi_manifold.manifolds import Euclidean, Sphere
from sbi_manifold.nn import RatioNetwork
from simulators.toy import DirectionTask
from simulators.toy.exact import ExactRatioEstimator

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def task():
    return DirectionTask(concentration=10.0)


@pytest.fixture(scope="module")
def posterior(task):
    return ManifoldPosterior(ExactRatioEstimator(task), task.prior)


def test_prior_and_manifold_are_checked_at_construction():
    with pytest.raises(ValueError, match=r"event_shape \(4,\).*Sphere\(2\)"):
        ManifoldNRE(HypersphericalUniform(4), Sphere(2))
    with pytest.raises(ValueError, match=r"does not live on Sphere\(2\).*unit vectors"):
        ManifoldNRE(UniformBox(-torch.ones(3), torch.ones(3)), Sphere(2))
    ManifoldNRE(UniformBox(-torch.ones(3), torch.ones(3)), Euclidean(3))  # the right pairing
    # A conditional prior is checked with the first contexts it is given.
    trainer = ManifoldNRE(lambda c: UniformBox(c - 1.0, c + 1.0), Sphere(2))
    theta = Sphere(2).random(4)
    with pytest.raises(ValueError, match="does not live on"):
        trainer.append_simulations(theta, torch.randn(4, 3), context=torch.zeros(4, 3))


def test_empty_simulations_and_sample_shapes(posterior, task):
    trainer = ManifoldNRE(task.prior, task.manifold)
    with pytest.raises(ValueError, match="hold no simulations"):
        trainer.append_simulations(torch.empty(0, 3), torch.empty(0, 3))
    theta = task.manifold.random(2, generator=torch.Generator().manual_seed(0))
    with pytest.raises(ValueError, match="x is complex"):  # not cast to its real part
        trainer.append_simulations(theta, torch.ones(2, 3, dtype=torch.complex64))
    x = torch.tensor([0.0, 0.0, 1.0])
    assert posterior.sample((0,), x).shape == (0, 3)
    assert posterior.sample((2, 0), x, method="mcmc").shape == (2, 0, 3)
    assert posterior.sample_batched((0,), x[None]).shape == (0, 1, 3)
    for bad in (-3, (-1,), (2, -2), 2.5, (2.5,), (3, 0.5)):  # not truncated to ints
        with pytest.raises(ValueError, match="sample_shape"):
            posterior.sample(bad, x)


def test_nan_in_the_observation_is_named(posterior):
    x = torch.tensor([0.0, float("nan"), 1.0])
    for call in (
        lambda: posterior.map(x),
        lambda: posterior.sample((10,), x),
        lambda: posterior.log_prob(Sphere(2).random(3), x),
        lambda: posterior.set_default_x(x),
    ):
        with pytest.raises(ValueError, match=r"^x has 1 non-finite entry"):
            call()
    with pytest.raises(ValueError, match="x has non-finite entries.*observation 1"):
        posterior.map_batched(torch.stack([torch.tensor([0.0, 0, 1]), x]))


def test_posterior_density_off_the_manifold_raises(posterior):
    x = torch.tensor([0.0, 0.0, 1.0])
    q = Sphere(2).random(5)
    assert torch.isfinite(posterior.log_prob(q, x)).all()
    with pytest.raises(ValueError, match="theta must hold unit vectors"):
        posterior.log_prob(3.0 * q, x)
    with pytest.raises(ValueError, match="theta must hold unit vectors"):
        posterior.log_prob_batched(3.0 * q[:, None], x[None])


def test_coverage_rejects_nan_and_off_manifold_true_parameters(posterior, task):
    theta, x = task.sample_joint(20, seed=0)
    ok = expected_coverage(posterior, (theta, x), (0.5,), num_samples=20)
    assert ok.ranks.shape == (20,)
    nan = theta.clone()
    nan[7] = float("nan")
    with pytest.raises(ValueError, match="non-finite row.*pair 7"):
        expected_coverage(posterior, (nan, x), (0.5,), num_samples=20)
    off = theta.clone()
    off[3] *= 2.0
    with pytest.raises(ValueError, match="unit vectors.*index \\(3,\\)"):
        expected_coverage(posterior, (off, x), (0.5,), num_samples=20)
    with pytest.raises(ValueError, match="non-finite row"):  # the per-pair path too
        expected_coverage(posterior, (nan, x), (0.5,), num_samples=20, sample_kwargs={"seed": 0})


def _trained_network():
    torch.manual_seed(0)
    theta = HypersphericalUniform(3).sample((64,))
    x = PowerSpherical(theta, torch.full((64,), 5.0)).sample()
    return RatioNetwork.from_data(Sphere(2), theta, x, hidden_features=16), theta, x


def test_checkpoint_with_flipped_bytes_is_rejected(tmp_path):
    net, theta, x = _trained_network()
    path = tmp_path / "est.pt"
    save_estimator(net, path)
    data = bytearray(path.read_bytes())
    weight = net.head.inp.weight.detach().contiguous().numpy().tobytes()
    start = bytes(data).find(weight)
    assert start > 0  # the tensor's bytes are stored as is
    for i in range(start, start + 200):
        data[i] ^= 0xFF
    bad = tmp_path / "flipped.pt"
    bad.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="corrupt"):
        load_estimator(bad)


def test_checkpoint_digest_catches_an_altered_tensor(tmp_path):
    net, theta, x = _trained_network()
    path = tmp_path / "est.pt"
    save_estimator(net, path)
    payload = torch.load(path, weights_only=True)
    payload["state_dict"]["head.out.1.bias"] += 1.0  # a valid file with a wrong tensor
    torch.save(payload, path)
    with pytest.raises(ValueError, match="digest of its tensors .* differs"):
        load_estimator(path)
    # Files of format version 1 (no digest) still load.
    del payload["digest"]
    payload["version"] = 1
    torch.save(payload, path)
    assert isinstance(load_estimator(path), RatioNetwork)
