"""The grasp prior p(h | V): position box, 20-mode antipodal orientation mixture, conditionals."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from simulators.grasping.hand.frames import APPROACH_AXIS, top_down_quaternion
from simulators.grasping.prior import (
    PriorConfig,
    grasp_prior,
    orientation_prior,
    prior_modes,
)
from simulators.grasping.vis import plot_prior_modes

LOW, HIGH = [-0.03, -0.02, 0.0], [0.04, 0.03, 0.06]


def _matrices(quats: np.ndarray) -> np.ndarray:
    return Rotation.from_quat(np.asarray(quats)[:, [1, 2, 3, 0]]).as_matrix()


def test_twenty_distinct_unit_modes():
    modes = prior_modes()
    assert modes.shape == (20, 4)
    np.testing.assert_allclose(np.linalg.norm(modes, axis=1), 1.0, atol=1e-12)
    overlap = np.abs(modes @ modes.T)  # |<q_i, q_j>| = 1 iff the same rotation
    np.fill_diagonal(overlap, 0.0)
    assert overlap.max() < 0.8


def test_mode_approach_axes():
    approach = _matrices(prior_modes()) @ APPROACH_AXIS
    np.testing.assert_allclose(approach[:4], np.tile([0.0, 0.0, -1.0], (4, 1)), atol=1e-12)
    side = approach[4:].reshape(4, 4, 3)
    np.testing.assert_allclose(side[..., 2], 0.0, atol=1e-12)
    expected = [[1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0]]
    for k in range(4):
        np.testing.assert_allclose(side[k], np.tile(expected[k], (4, 1)), atol=1e-12)
    # within a group the modes differ by quarter turns about the approach axis only
    rots = _matrices(prior_modes())
    for g in range(5):
        for j in range(1, 4):
            rel = rots[4 * g].T @ rots[4 * g + j]
            angle = Rotation.from_matrix(rel).as_rotvec()
            np.testing.assert_allclose(
                angle,
                APPROACH_AXIS * j * np.pi / 2 if j < 3 else -APPROACH_AXIS * np.pi / 2,
                atol=1e-9,
            )
    top = top_down_quaternion()
    assert np.isclose(np.abs(prior_modes()[:4] @ top).max(), 1.0)


def test_samples_lie_in_the_box_and_on_the_sphere():
    torch.manual_seed(0)
    prior = grasp_prior(LOW, HIGH)
    assert prior.event_shape == (7,) and prior.batch_shape == ()
    h = prior.sample((4000,))
    assert h.shape == (4000, 7)
    assert (h[:, :3] >= torch.tensor(LOW)).all() and (h[:, :3] <= torch.tensor(HIGH)).all()
    torch.testing.assert_close(h[:, 3:].norm(dim=-1), torch.ones(4000), atol=1e-5, rtol=0)
    box = prior.distributions[0]
    u = box.to_unit(h[:, :3])
    assert u.abs().max() <= 1.0 + 1e-6
    torch.testing.assert_close(box.from_unit(u), h[:, :3])
    assert torch.isfinite(prior.log_prob(h)).all()
    # draws concentrate near the modes: most lie within 60 degrees of one of them
    modes = torch.as_tensor(prior_modes(), dtype=h.dtype)
    closeness = (h[:, 3:] @ modes.T).abs().max(dim=1).values
    assert (closeness > np.cos(np.radians(30))).float().mean() > 0.5


def test_log_prob_is_antipodal_and_peaks_at_the_modes():
    prior = grasp_prior(LOW, HIGH)
    h = prior.sample((500,))
    flipped = torch.cat([h[:, :3], -h[:, 3:]], dim=1)
    torch.testing.assert_close(prior.log_prob(h), prior.log_prob(flipped))
    q = orientation_prior()
    modes = torch.as_tensor(prior_modes(), dtype=torch.float32)
    random = torch.nn.functional.normalize(torch.randn(500, 4), dim=-1)
    assert q.log_prob(modes).min() > q.log_prob(random).median()
    outside = h[:1].clone()
    outside[0, 0] = 1.0
    strict = grasp_prior(LOW, HIGH, validate_args=True)  # importing sbi turns torch's default off
    with pytest.raises(ValueError, match="within the support"):
        strict.log_prob(outside)
    lenient = grasp_prior(LOW, HIGH, validate_args=False)
    assert lenient.log_prob(outside).item() == float("-inf")


def test_batched_boxes_and_config():
    low = torch.tensor([LOW, [0.0, 0.0, 0.0]])
    high = torch.tensor([HIGH, [0.05, 0.05, 0.0]])  # a flat box is widened to min_extent
    prior = grasp_prior(low, high, PriorConfig(min_extent=0.01))
    assert prior.batch_shape == (2,) and prior.event_shape == (7,)
    h = prior.sample((100,))
    assert h.shape == (100, 2, 7)
    assert h[:, 1, 2].min() >= -0.005 - 1e-6 and h[:, 1, 2].max() <= 0.005 + 1e-6
    assert prior.distributions[1].concentration.unique().item() == 8.0
    with pytest.raises(ValueError, match="bbox"):
        grasp_prior([0.0, 0.0, 0.1], [0.1, 0.1, 0.0])
    with pytest.raises(ValueError, match="shape"):
        grasp_prior([0.0, 0.0], [0.1, 0.1])
    for field, value in (("concentration", -1.0), ("padding", float("nan")), ("min_extent", 0.0)):
        with pytest.raises(ValueError, match=f"PriorConfig.{field} must be a finite number"):
            PriorConfig(**{field: value})
    assert PriorConfig(concentration=0.0).concentration == 0.0  # kappa = 0: uniform directions


def test_plot_prior_modes(tmp_path):
    path = plot_prior_modes(str(tmp_path / "modes.png"))
    with open(path, "rb") as fh:
        assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
