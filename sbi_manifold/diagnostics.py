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


def _stack_pairs(pairs: object) -> tuple[Tensor, Tensor, Tensor | None]:
    """pairs as batched tensors (theta (N, D), x (N, *X), context (N, *C) or None)."""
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
        if theta.dim() != 2:
            raise ValueError(f"pairs' theta must have shape (N, D), got {tuple(theta.shape)}")
        return theta, x, context
    items = list(pairs)  # type: ignore[call-overload]
    for i, item in enumerate(items):
        if not isinstance(item, (tuple, list)) or len(item) not in (2, 3):
            raise ValueError(f"pairs[{i}] must be (theta, x) or (theta, x, context)")
    if not items:
        return torch.empty(0, 0), torch.empty(0), None
    theta = torch.stack([torch.as_tensor(it[0]).reshape(-1) for it in items])
    x = torch.stack([torch.as_tensor(it[1]) for it in items])
    has_context = [len(it) == 3 and it[2] is not None for it in items]
    if any(has_context) and not all(has_context):
        raise ValueError("pairs must all carry a context or none")
    context = torch.stack([torch.as_tensor(it[2]) for it in items]) if all(has_context) else None
    return theta, x, context


def _check_true_parameters(theta: Tensor, manifold: Manifold | None) -> None:
    """NaN or off-manifold true parameters would count as misses: raise, naming the pair."""
    finite = torch.isfinite(theta).all(-1)
    if not finite.all():
        i = int(torch.nonzero(~finite)[0])
        raise ValueError(
            f"pairs' theta has {int((~finite).sum())} non-finite row(s), first at pair {i}: "
            "a true parameter must be a point of the manifold"
        )
    if manifold is None:
        return
    for i in range(0, len(theta), 4096):  # check in chunks to name the pair
        try:
            manifold.check(theta[i : i + 4096].float(), "pairs' theta")
        except ValueError as err:
            raise ValueError(
                f"{err} (pair offset {i}); true parameters must lie on the manifold"
            ) from err


def _ranks_batched(posterior, theta, x, context, num_samples, seed, batch_size) -> Tensor:
    """HPD ranks from ``sample_batched`` and ``log_prob_batched``, B observations at a time."""
    ranks = []
    for i, start in enumerate(range(0, len(theta), batch_size)):
        part = slice(start, start + batch_size)
        c = None if context is None else context[part]
        samples = posterior.sample_batched((num_samples,), x[part], c, seed=seed + i)
        lp_samples = posterior.log_prob_batched(samples, x[part], c)  # (n, B)
        lp_true = posterior.log_prob_batched(theta[part][None].float(), x[part], c)[0]
        ranks.append(_ranks_from(lp_true, lp_samples.T, start))
    return torch.cat(ranks)


def _ranks_from(lp_true: Tensor, lp_samples: Tensor, offset: int) -> Tensor:
    if torch.isnan(lp_true).any():
        i = offset + int(torch.nonzero(torch.isnan(lp_true))[0])
        raise ValueError(f"the posterior's log density is NaN at the true parameter of pair {i}")
    if torch.isnan(lp_samples).any():
        i = offset + int(torch.nonzero(torch.isnan(lp_samples).any(-1))[0])
        raise ValueError(f"the posterior's log density is NaN at samples of pair {i}")
    return hpd_ranks(lp_true.double().cpu(), lp_samples.double().cpu())


def expected_coverage(
    posterior: object,
    pairs: tuple[Tensor, ...] | Iterable[tuple[Tensor, ...]],
    levels: Sequence[float] | Tensor = (0.5, 0.8, 0.95),
    num_samples: int = 1000,
    seed: int = 0,
    sample_kwargs: dict | None = None,
    batch_size: int = 100,
) -> CoverageResult:
    """Empirical coverage of the posterior's HPD regions at the given levels.

    A posterior with ``sample_batched`` and ``log_prob_batched`` (a :class:`ManifoldPosterior`)
    is evaluated ``batch_size`` observations at a time, vectorised, with SIR samples; with
    ``sample_kwargs`` (e.g. ``{"method": "mcmc"}``), or for other posteriors, pair by pair
    through ``sample`` and ``log_prob``. True parameters that are not finite or not on the
    posterior's manifold, and NaN log densities, raise instead of counting as misses.

    Args:
        posterior: anything with ``sample(shape, x=, context=, seed=, ...)`` and
            ``log_prob(theta, x=, context=)`` (e.g. a :class:`ManifoldPosterior`).
        pairs: joint draws, either a tuple of batched tensors ``(theta (N, D), x (N, *X))``
            or ``(theta, x, context)``, or an iterable of per-pair tuples.
        levels: nominal levels in (0, 1).
        num_samples: posterior samples per pair.
        seed: base seed (batch i, or pair i on the per-pair path, uses seed + i).
        sample_kwargs: extra keyword arguments for ``posterior.sample`` (per-pair path).
        batch_size: observations per vectorised call.

    Returns:
        :class:`CoverageResult`.
    """
    lv = torch.as_tensor(levels, dtype=torch.float64).reshape(-1)
    if lv.numel() == 0 or (lv <= 0).any() or (lv >= 1).any():
        raise ValueError(f"levels must lie in (0, 1), got {lv.tolist()}")
    if num_samples < 1:
        raise ValueError(f"num_samples must be >= 1, got {num_samples}")
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    theta, x, context = _stack_pairs(pairs)
    if len(theta) == 0:
        raise ValueError("pairs is empty")
    _check_true_parameters(theta, getattr(posterior, "manifold", None))
    vectorised = (
        not sample_kwargs
        and hasattr(posterior, "sample_batched")
        and hasattr(posterior, "log_prob_batched")
    )
    if vectorised:
        r = _ranks_batched(posterior, theta, x, context, num_samples, seed, batch_size)
    else:
        kwargs = dict(sample_kwargs or {})
        ranks = []
        for i in range(len(theta)):
            c = None if context is None else context[i]
            samples = posterior.sample((num_samples,), x=x[i], context=c, seed=seed + i, **kwargs)
            lp_samples = posterior.log_prob(samples, x=x[i], context=c).reshape(1, -1)
            lp_true = posterior.log_prob(theta[i].reshape(1, -1), x=x[i], context=c).reshape(1)
            ranks.append(_ranks_from(lp_true, lp_samples, i))
        r = torch.cat(ranks)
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
