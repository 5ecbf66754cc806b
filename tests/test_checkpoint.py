"""Checkpoints: identical outputs after a round trip; clear errors for bad files."""

import pytest
import torch

from sbi_manifold.distributions import HypersphericalUniform, PowerSpherical
from sbi_manifold.inference import EnsembleRatioEstimator, ManifoldNRE
from sbi_manifold.inference.checkpoint import load_estimator, save_estimator
from sbi_manifold.manifolds import Euclidean, Product, Quaternion, Sphere
from sbi_manifold.nn import RatioNetwork


@pytest.fixture(scope="module")
def trained():
    torch.set_num_threads(1)
    torch.manual_seed(0)
    theta = HypersphericalUniform(3).sample((300,))
    x = PowerSpherical(theta, torch.full((300,), 5.0)).sample()
    trainer = ManifoldNRE(HypersphericalUniform(3), Sphere(2)).append_simulations(theta, x)
    return trainer.train(max_epochs=2), trainer.train(ensemble=2, max_epochs=1), theta, x


def test_round_trip_single(trained, tmp_path):
    est, _, theta, x = trained
    path = tmp_path / "est.pt"
    save_estimator(est, path)
    loaded = load_estimator(path)
    assert isinstance(loaded, RatioNetwork) and loaded is not est
    torch.testing.assert_close(loaded(theta, x), est(theta, x), rtol=0, atol=0)
    assert loaded.history == est.history
    assert loaded.manifold == est.manifold


def test_round_trip_ensemble(trained, tmp_path):
    _, ensemble, theta, x = trained
    path = tmp_path / "ensemble.pt"
    save_estimator(ensemble, path)
    loaded = load_estimator(path)
    assert isinstance(loaded, EnsembleRatioEstimator) and len(loaded) == 2
    torch.testing.assert_close(loaded(theta, x), ensemble(theta, x), rtol=0, atol=0)
    assert loaded.history == ensemble.history
    assert loaded.estimators[1].history == ensemble.history[1]


def test_round_trip_with_user_embedding_net_and_context(tmp_path):
    manifold = Product(Euclidean(3), Quaternion())

    def build():
        return RatioNetwork(
            manifold, (2, 4), (3,), embedding_net=torch.nn.Sequential(
                torch.nn.Flatten(), torch.nn.Linear(8, 6)), hidden_features=16,
        )  # fmt: skip

    est = build()
    path = tmp_path / "custom.pt"
    save_estimator(est, path)
    with pytest.raises(ValueError, match="template"):
        load_estimator(path)
    torch.manual_seed(123)
    loaded = load_estimator(path, template=build())
    theta, x, c = manifold.random(7), torch.randn(7, 2, 4), torch.randn(7, 3)
    torch.testing.assert_close(loaded(theta, x, c), est(theta, x, c), rtol=0, atol=0)


def test_mismatched_template_is_rejected(trained, tmp_path):
    est, _, _, _ = trained
    path = tmp_path / "est.pt"
    save_estimator(est, path)
    other = RatioNetwork(Sphere(2), (3,), hidden_features=32)
    with pytest.raises(ValueError, match="hidden_features: file has 128, template has 32"):
        load_estimator(path, template=other)
    with pytest.raises(ValueError, match="manifold"):
        load_estimator(path, template=RatioNetwork(Euclidean(3), (3,)))


def test_corrupt_missing_and_foreign_files(trained, tmp_path):
    est, _, _, _ = trained
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_estimator(tmp_path / "nothing.pt")
    path = tmp_path / "est.pt"
    save_estimator(est, path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="corrupt"):
        load_estimator(path)
    path.write_bytes(b"not a checkpoint at all")
    with pytest.raises(ValueError, match="corrupt"):
        load_estimator(path)
    torch.save({"weights": torch.zeros(3)}, path)
    with pytest.raises(ValueError, match="not an sbi_manifold"):
        load_estimator(path)


def test_load_uses_weights_only(trained, tmp_path):
    # A file that needs arbitrary unpickling is refused instead of executed.
    path = tmp_path / "pickled.pt"
    torch.save({"format": "sbi_manifold.ratio_estimator", "obj": object()}, path)
    with pytest.raises(ValueError, match="corrupt"):
        load_estimator(path)


def test_a_loaded_network_is_its_own_template_and_saves_the_same_architecture(tmp_path):
    """The rebuilt network keeps the file's z-scoring flags: loading a checkpoint into a
    network loaded from it, or the original into a checkpoint of the loaded one, works."""
    torch.manual_seed(0)
    manifold = Product(Euclidean(3), Quaternion())
    theta, x, c = manifold.random(40), torch.randn(40, 4), torch.randn(40, 2)
    est = RatioNetwork.from_data(manifold, theta, x, c, hidden_features=16)
    assert est.config.z_score_x and est.config.z_score_context
    path, again = tmp_path / "est.pt", tmp_path / "again.pt"
    save_estimator(est, path)
    loaded = load_estimator(path)
    assert loaded.config == est.config
    torch.testing.assert_close(load_estimator(path, template=loaded)(theta, x, c), est(theta, x, c))
    save_estimator(loaded, again)
    torch.testing.assert_close(load_estimator(again, template=est)(theta, x, c), est(theta, x, c))


def test_files_of_the_wrong_structure_raise_value_errors(trained, tmp_path):
    """Entries of the wrong type, a version-1 file without an architecture class and a
    history that is not a training record are reported, not raised as raw exceptions."""
    est, _, _, _ = trained
    path = tmp_path / "est.pt"
    save_estimator(est, path)
    payload = torch.load(path, weights_only=True)
    cases = [
        ({"state_dict": [1, 2]}, "'state_dict' entry is a list"),
        ({"spec": "RatioNetwork"}, "'spec' entry is a str"),
        ({"version": 1, "digest": None, "spec": {"x_shape": [3]}}, "architecture description"),
        ({"history": {"epochs": 3, "colour": "red"}}, "training history"),
    ]
    for change, message in cases:
        bad = {**payload, **change}
        if bad["digest"] is None:
            del bad["digest"]
        torch.save(bad, path)
        with pytest.raises(ValueError, match=message):
            load_estimator(path)
