"""Coverage and C2ST: nominal for exact posteriors, alarmed by wrong ones; plots are written."""

import pytest
import torch

from sbi_manifold.diagnostics import (
    c2st,
    expected_coverage,
    hpd_ranks,
    sign_invariant_features,
)
from sbi_manifold.inference.posterior import ManifoldPosterior
from sbi_manifold.manifolds import Euclidean, Product, Quaternion, Sphere
from sbi_manifold.plots import coverage_plot, rotation_scatter, sphere_scatter
from simulators.toy import DirectionTask, RotationTask
from simulators.toy.exact import ExactRatioEstimator

# Tiny networks and batches: one thread is faster, and the machine is shared.
torch.set_num_threads(1)

LEVELS = (0.2, 0.5, 0.8, 0.95)


class ExactPosterior:
    """The task's closed-form posterior behind the posterior interface."""

    def __init__(self, task):
        self.task = task

    def sample(self, shape, x, context=None, seed=0):
        return self.task.reference_posterior(x, shape[0], seed=seed)

    def log_prob(self, theta, x, context=None):
        return self.task.log_posterior(theta.double(), x.double())


class TemperedRatio(ExactRatioEstimator):
    """The exact log ratio times a factor: > 1 is overconfident, < 1 underconfident."""

    def __init__(self, task, factor):
        super().__init__(task)
        self.factor = factor

    def log_ratio_from_embedding(self, theta, embedding):
        return self.factor * super().log_ratio_from_embedding(theta, embedding)


def _within(result, sigmas=3.0):
    return bool(((result.coverage - result.levels).abs() <= sigmas * result.stderr + 0.01).all())


@pytest.mark.parametrize("task", [DirectionTask(), RotationTask()], ids=lambda t: t.name)
def test_exact_posterior_coverage_is_nominal(task):
    pairs = task.sample_joint(300, seed=0)
    res = expected_coverage(ExactPosterior(task), pairs, LEVELS, num_samples=300)
    assert res.ranks.shape == (300,) and _within(res)


def test_manifold_posterior_with_exact_ratio_is_calibrated_and_tempering_is_caught():
    task = DirectionTask(concentration=10.0)
    pairs = task.sample_joint(300, seed=1)
    exact = ManifoldPosterior(ExactRatioEstimator(task), task.prior)
    res = expected_coverage(exact, pairs, LEVELS, num_samples=300)
    assert _within(res)
    over = ManifoldPosterior(TemperedRatio(task, 4.0), task.prior)
    under = ManifoldPosterior(TemperedRatio(task, 0.25), task.prior)
    res_over = expected_coverage(over, pairs, LEVELS, num_samples=300)
    res_under = expected_coverage(under, pairs, LEVELS, num_samples=300)
    assert res_over.max_shortfall() > 0.2
    assert float((res_under.coverage - res_under.levels).min()) > -0.02
    assert float(res_under.coverage[1]) > 0.7


def test_pairs_as_a_list_of_tuples():
    task = DirectionTask()
    theta, x = task.sample_joint(20, seed=2)
    res = expected_coverage(
        ExactPosterior(task), list(zip(theta, x, strict=True)), (0.5,), num_samples=50
    )
    assert res.coverage.shape == (1,) and set(res.as_dict()) == {"levels", "coverage", "stderr"}


def test_hpd_ranks():
    # The rank is the share of samples strictly denser than the truth: rows where "denser",
    # "less dense" and "at least as dense" give three different answers (a tie in row 1).
    lp_true = torch.tensor([0.0, 1.0, 5.0])
    lp_samples = torch.tensor([[-1.0, 1.0, 2.0, 3.0], [1.0, 0.5, 2.0, -3.0], [-1.0, 0.0, 1.0, 2.0]])
    ranks = hpd_ranks(lp_true, lp_samples)
    assert ranks.dtype == torch.float64
    torch.testing.assert_close(ranks, torch.tensor([0.75, 0.25, 0.0], dtype=torch.float64))


def test_c2st_same_and_shifted():
    gen = torch.Generator().manual_seed(0)
    a = torch.randn(500, 3, generator=gen)
    b = torch.randn(500, 3, generator=gen)
    assert abs(c2st(a, b, seed=0) - 0.5) < 0.07
    assert c2st(a, b + torch.tensor([2.0, 0.0, 0.0]), seed=0) > 0.8


def test_c2st_is_sign_invariant_for_quaternions():
    task = RotationTask()
    _, x = task.sample_joint(1, seed=3)
    q = task.reference_posterior(x[0], 600, seed=0)
    q = torch.where(q[:, :1] < 0, -q, q)  # all with w >= 0
    flipped = -task.reference_posterior(x[0], 600, seed=1)
    flipped = torch.where(flipped[:, :1] > 0, -flipped, flipped)  # all with w <= 0
    assert abs(c2st(q, flipped, manifold=Quaternion()) - 0.5) < 0.07
    assert c2st(q, flipped) > 0.9  # as raw 4-vectors they look different
    feats = sign_invariant_features(
        torch.cat([torch.zeros(2, 3), q[:2]], 1), Product(Euclidean(3), Quaternion())
    )
    assert feats.shape == (2, 13)


def test_plots_are_written(tmp_path):
    task = DirectionTask()
    pairs = task.sample_joint(30, seed=4)
    res = expected_coverage(ExactPosterior(task), pairs, (0.25, 0.5, 0.75), num_samples=50)
    coverage_plot([res, res], labels=["a", "b"], path=tmp_path / "cov.png")
    pts = Sphere(2).random(100)
    sphere_scatter(
        pts,
        reference=pts,
        truth=pts[0],
        estimate=pts[1],
        path=tmp_path / "s.png",
        title="directions",
    )
    rotation_scatter(
        Quaternion().random(50), truth=Quaternion().random(1)[0], path=tmp_path / "r.png"
    )
    for name in ("cov.png", "s.png", "r.png"):
        assert (tmp_path / name).stat().st_size > 1000


def test_bad_arguments():
    task = DirectionTask()
    post = ExactPosterior(task)
    pairs = task.sample_joint(5, seed=5)
    with pytest.raises(ValueError, match="levels"):
        expected_coverage(post, pairs, (0.0, 0.5))
    with pytest.raises(ValueError, match="first dimension"):
        expected_coverage(post, (pairs[0], pairs[1][:3]))
    with pytest.raises(ValueError, match="empty"):
        expected_coverage(post, [])
    with pytest.raises(ValueError, match="same D"):
        c2st(torch.randn(20, 3), torch.randn(20, 4))
    with pytest.raises(ValueError, match="non-finite"):
        c2st(torch.full((20, 3), float("nan")), torch.randn(20, 3))
    with pytest.raises(ValueError, match="labels"):
        coverage_plot(expected_coverage(post, pairs, (0.5,), num_samples=10), labels=["a", "b"])
    with pytest.raises(ValueError, match="points"):
        sphere_scatter(torch.randn(5, 4))
