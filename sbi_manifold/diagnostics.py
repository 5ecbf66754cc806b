r"""Diagnostics on manifolds: expected coverage of HPD regions and classifier two-sample tests.

**Expected coverage** (Hermans et al. 2022, "A trust crisis in simulation-based inference?").
For a pair :math:`(\theta^*, x)` from the joint, the highest-posterior-density region of level
:math:`\alpha` is :math:`\{\theta : \hat p(\theta \mid x) \ge t_\alpha\}` with mass
:math:`\alpha`. With posterior samples :math:`\theta_1..\theta_n` and the unnormalised
density, the HPD rank

.. math:: \rho = \frac{1}{n} \sum_j \mathbb{1}[\hat p(\theta_j \mid x) > \hat p(\theta^* \mid x)]

is the smallest level whose region contains :math:`\theta^*`; the empirical coverage at
:math:`\alpha` is the fraction of pairs with :math:`\rho < \alpha`. A calibrated posterior gives
coverage :math:`\alpha` (up to Monte Carlo error :math:`\sqrt{\alpha(1-\alpha)/N}`); below
:math:`\alpha` means overconfident. Only densities with respect to one base measure are compared,
so the test holds on any manifold and is invariant to the posterior's normalising constant.

**C2ST** (Lopez-Paz & Oquab 2017; as in sbibm): the cross-validated accuracy of a classifier
telling samples of :math:`p` from samples of :math:`q`; 0.5 when they are the same law, 1 when
they are separable. Points of :class:`~sbi_manifold.manifolds.Quaternion` factors enter through
the sign-invariant features :math:`q q^\top` so that :math:`q` and :math:`-q` are the same
rotation.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from sbi_manifold.manifolds import Manifold, Quaternion

__all__ = [
    "CoverageResult",
    "expected_coverage",
    "hpd_ranks",
    "c2st",
    "sign_invariant_features",
    "coverage_standard_error",
]


@dataclass
class CoverageResult:
    """Nominal versus empirical coverage.

    Attributes:
        levels: nominal credibility levels, shape (L,).
        coverage: empirical coverage at each level, shape (L,).
        stderr: binomial standard error of each coverage, shape (L,).
        ranks: HPD rank of every pair, shape (N,).
    """

    levels: Tensor
    coverage: Tensor
    stderr: Tensor
    ranks: Tensor

    def max_shortfall(self) -> float:
        """max over levels of (nominal - empirical); > 0 means overconfident somewhere."""
        return float((self.levels - self.coverage).max())

    def as_dict(self) -> dict[str, list[float]]:
        """Plain lists: levels, coverage, stderr."""
        return {
            "levels": self.levels.tolist(),
            "coverage": self.coverage.tolist(),
            "stderr": self.stderr.tolist(),
        }


def hpd_ranks(log_prob_true: Tensor, log_prob_samples: Tensor) -> Tensor:
    """HPD ranks: fraction of samples denser than the true value.

    Args:
        log_prob_true: (N,) log density at each true parameter.
        log_prob_samples: (N, n) log density at n posterior samples for each pair.

    Returns:
        Ranks in [0, 1], shape (N,).
    """
    return (log_prob_samples > log_prob_true[:, None]).double().mean(-1)


def _iter_pairs(pairs: object) -> Iterable[tuple[Tensor, Tensor, Tensor | None]]:
    if (
        isinstance(pairs, tuple)
        and len(pairs) in (2, 3)
        and all(isinstance(p, Tensor) or p is None for p in pairs)
    ):
        theta, x = pairs[0], pairs[1]
        context = pairs[2] if len(pairs) == 3 else None
        if theta.shape[0] != x.shape[0] or (context is not None and context.shape[0] != x.shape[0]):
            raise ValueError(
                f"pairs must share their first dimension, got theta {tuple(theta.shape)}, "
                f"x {tuple(x.shape)}"
            )
        for i in range(theta.shape[0]):
            yield theta[i], x[i], None if context is None else context[i]
        return
    for i, item in enumerate(pairs):  # type: ignore[attr-defined]
        if not isinstance(item, (tuple, list)) or len(item) not in (2, 3):
            raise ValueError(f"pairs[{i}] must be (theta, x) or (theta, x, context)")
        yield item[0], item[1], item[2] if len(item) == 3 else None


def expected_coverage(
    posterior: object,
    pairs: tuple[Tensor, ...] | Iterable[tuple[Tensor, ...]],
    levels: Sequence[float] | Tensor = (0.5, 0.8, 0.95),
    num_samples: int = 1000,
    seed: int = 0,
    sample_kwargs: dict | None = None,
) -> CoverageResult:
    """Empirical coverage of the posterior's HPD regions at the given levels.

    Args:
        posterior: anything with ``sample(shape, x=, context=, seed=, ...)`` and
            ``log_prob(theta, x=, context=)`` (e.g. a :class:`ManifoldPosterior`).
        pairs: joint draws, either a tuple of batched tensors ``(theta (N, D), x (N, *X))``
            or ``(theta, x, context)``, or an iterable of per-pair tuples.
        levels: nominal levels in (0, 1).
        num_samples: posterior samples per pair.
        seed: base seed; pair i samples with seed + i.
        sample_kwargs: extra keyword arguments for ``posterior.sample``.

    Returns:
        :class:`CoverageResult`.
    """
    lv = torch.as_tensor(levels, dtype=torch.float64).reshape(-1)
    if lv.numel() == 0 or (lv <= 0).any() or (lv >= 1).any():
        raise ValueError(f"levels must lie in (0, 1), got {lv.tolist()}")
    if num_samples < 1:
        raise ValueError(f"num_samples must be >= 1, got {num_samples}")
    kwargs = dict(sample_kwargs or {})
    ranks = []
    for i, (theta, x, context) in enumerate(_iter_pairs(pairs)):
        samples = posterior.sample((num_samples,), x=x, context=context, seed=seed + i, **kwargs)
        lp_samples = posterior.log_prob(samples, x=x, context=context).reshape(1, -1)
        lp_true = posterior.log_prob(theta.reshape(1, -1), x=x, context=context).reshape(1)
        if not torch.isfinite(lp_true).all():
            lp_true = torch.full_like(lp_true, float("-inf"))
        ranks.append(hpd_ranks(lp_true.double(), lp_samples.double())[0])
    if not ranks:
        raise ValueError("pairs is empty")
    r = torch.stack(ranks)
    cov = (r[:, None] < lv[None, :]).double().mean(0)
    stderr = torch.sqrt(lv * (1 - lv) / len(r))
    return CoverageResult(lv, cov, stderr, r)


def sign_invariant_features(points: Tensor, manifold: Manifold | None = None) -> Tensor:
    """Features for classifiers: quaternion factors become the 10 entries of q q^T.

    Args:
        points: (N, D).
        manifold: the points' manifold; None keeps the points as they are.

    Returns:
        (N, F) with F = D + 6 per quaternion factor.
    """
    if manifold is None:
        return points
    parts = []
    for f, part in zip(manifold.factors, manifold.split(points), strict=True):
        if isinstance(f, Quaternion):
            i, j = torch.triu_indices(4, 4)
            parts.append((part[:, :, None] * part[:, None, :])[:, i, j])
        else:
            parts.append(part)
    return torch.cat(parts, -1)


def c2st(
    samples_p: Tensor,
    samples_q: Tensor,
    manifold: Manifold | None = None,
    features: Callable[[Tensor], Tensor] | None = None,
    seed: int = 0,
    n_folds: int = 5,
    max_steps: int = 1000,
    patience: int = 50,
) -> float:
    """Classifier two-sample test accuracy between two sample sets (sbibm's recipe, in torch).

    Both sets are z-scored with the mean and standard deviation of ``samples_p``. For each of
    ``n_folds`` stratified folds, an MLP with two hidden layers of 10 x F units (F the number
    of features, as in sbibm) is trained on the other folds by full-batch Adam, stopped when
    the loss on a held-out tenth of its training data has not improved for ``patience`` steps
    (the best weights are kept), and scored on the fold; the mean accuracy is returned.

    Args:
        samples_p, samples_q: samples of shape (N, D) and (M, D).
        manifold: their manifold; quaternion factors are embedded sign-invariantly.
        features: a custom feature map (N, D) -> (N, F), used instead of ``manifold``'s.
        seed: seed of the folds and of the classifiers.
        n_folds: number of cross-validation folds (>= 2).
        max_steps, patience: the training budget per fold and the early-stopping patience.

    Returns:
        Accuracy in [0, 1]: about 0.5 for the same law, near 1 for separable laws.
    """
    for name, s in (("samples_p", samples_p), ("samples_q", samples_q)):
        if not isinstance(s, Tensor) or s.dim() != 2 or s.shape[0] < n_folds:
            raise ValueError(f"{name} must be a tensor of shape (N >= n_folds, D)")
        if not torch.isfinite(s).all():
            raise ValueError(f"{name} has non-finite entries")
    if samples_p.shape[1] != samples_q.shape[1]:
        raise ValueError(
            f"samples_p and samples_q must have the same D, got {samples_p.shape[1]} and "
            f"{samples_q.shape[1]}"
        )
    if n_folds < 2:
        raise ValueError(f"n_folds must be >= 2, got {n_folds}")
    fmap = features or (lambda s: sign_invariant_features(s, manifold))
    p = fmap(samples_p.detach().float())
    q = fmap(samples_q.detach().float())
    mean, std = p.mean(0), p.std(0)
    std = torch.where(std < 1e-6, torch.ones_like(std), std)
    data = torch.cat([(p - mean) / std, (q - mean) / std])
    target = torch.cat([torch.zeros(len(p)), torch.ones(len(q))])
    gen = torch.Generator().manual_seed(seed)
    # Stratified folds: each class is shuffled and dealt round-robin into the folds.
    fold = torch.empty(len(data), dtype=torch.long)
    for cls in (0.0, 1.0):
        idx = torch.nonzero(target == cls).squeeze(1)
        idx = idx[torch.randperm(len(idx), generator=gen)]
        fold[idx] = torch.arange(len(idx)) % n_folds
    scores = []
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # such small networks train several times faster on one thread
    try:
        for k in range(n_folds):
            train, test = fold != k, fold == k
            net = _fit_classifier(data[train], target[train], gen, max_steps, patience)
            with torch.no_grad():
                pred = (net(data[test]).squeeze(-1) > 0).float()
            scores.append(float((pred == target[test]).float().mean()))
    finally:
        torch.set_num_threads(threads)
    return float(np.mean(scores))


def _fit_classifier(
    x: Tensor, y: Tensor, gen: torch.Generator, max_steps: int, patience: int
) -> torch.nn.Module:
    """Full-batch Adam on a 2-hidden-layer ReLU MLP, early-stopped on a held-out tenth."""
    width = 10 * x.shape[1]
    perm = torch.randperm(len(x), generator=gen)
    n_val = max(len(x) // 10, 1)
    val, fit = perm[:n_val], perm[n_val:]
    with torch.random.fork_rng():
        torch.manual_seed(int(torch.randint(0, 2**31 - 1, (1,), generator=gen)))
        net = torch.nn.Sequential(
            torch.nn.Linear(x.shape[1], width),
            torch.nn.ReLU(),
            torch.nn.Linear(width, width),
            torch.nn.ReLU(),
            torch.nn.Linear(width, 1),
        )
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    loss_fn = torch.nn.BCEWithLogitsLoss()
    best, best_state, since = float("inf"), None, 0
    for _ in range(max_steps):
        opt.zero_grad()
        loss_fn(net(x[fit]).squeeze(-1), y[fit]).backward()
        opt.step()
        with torch.no_grad():
            val_loss = float(loss_fn(net(x[val]).squeeze(-1), y[val]))
        if val_loss < best - 1e-4:
            best, since = val_loss, 0
            best_state = {k: v.clone() for k, v in net.state_dict().items()}
        else:
            since += 1
            if since >= patience:
                break
    if best_state is not None:
        net.load_state_dict(best_state)
    return net


def coverage_standard_error(level: float, num_pairs: int) -> float:
    """sqrt(level (1 - level) / num_pairs): Monte Carlo error of a coverage estimate."""
    return math.sqrt(level * (1 - level) / num_pairs)
