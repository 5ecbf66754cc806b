r"""The posterior of a ratio estimator on a manifold: log density, MAP/MLE and sampling.

With a ratio estimator :math:`\hat r(\theta, x \mid c) \approx p(x \mid \theta, c) / p(x \mid c)`
and a prior :math:`p(\theta \mid c)` (a distribution, or a conditional prior
``context -> distribution``), the posterior is

.. math::

    p(\theta \mid x, c) = \hat r(\theta, x \mid c)\, p(\theta \mid c),

whose logarithm :meth:`ManifoldPosterior.log_prob` returns (normalised only when
:math:`\hat r` is exact). The observation (and context) are embedded once per call and the
embedding reused for every :math:`\theta`, so MAP from many starts and batched MCMC cost one
head evaluation per point. :meth:`~ManifoldPosterior.map` follows the paper's protocol
(:mod:`sbi_manifold.inference.map`), with projected steps on the box of a box-uniform prior
factor (that of the given context for a conditional prior); :meth:`~ManifoldPosterior.sample` offers
sampling-importance-resampling from the prior and Riemannian MCMC
(:mod:`sbi_manifold.inference.mcmc`). Every returned point lies on the manifold.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from torch import Tensor, nn
from torch.distributions import Distribution

from sbi_manifold.distributions import check_conditional_prior, is_conditional_prior
from sbi_manifold.distributions.support import support_safe_log_prob, without_validation
from sbi_manifold.inference.batched import BatchedPosterior, sample_shape_of
from sbi_manifold.inference.map import (
    MAPResult,
    Stopping,
    evaluate_in_chunks,
    riemannian_map,
    support_box,
)
from sbi_manifold.inference.mcmc import MCMCResult, SIRResult, metropolis, sir
from sbi_manifold.manifolds import Manifold
from sbi_manifold.utils.devices import distribution_device, on_device
from sbi_manifold.utils.random import seeded

__all__ = ["ManifoldPosterior", "seeded"]


class ManifoldPosterior(BatchedPosterior):
    r"""Posterior :math:`\hat r(\theta, x \mid c)\, p(\theta \mid c)` on a manifold.

    Args:
        estimator: a ratio estimator (``nn.Module``) with ``embed(x, context)`` and
            ``log_ratio_given(embedding)`` (see
            :class:`~sbi_manifold.inference.estimator.RatioEstimator`), or any module whose
            ``forward(theta (B, D), x (B, *X), context)`` returns log r (B,).
        prior: a distribution with event_shape (D,), or a conditional prior ``context (B, *C)
            -> Distribution`` with batch_shape (B,).
        manifold: the parameter manifold; defaults to ``estimator.manifold``.
        device: where the estimator and every computation go (``"cpu"``, ``"cuda"``, ...);
            default: the estimator's device. The prior may stay on the CPU: its draws and
            densities are moved.

    Observations ``x`` are single observations of shape ``x_shape`` (or ``(1, *x_shape)``),
    contexts likewise; :meth:`set_default_x` stores them as in sbi.
    """

    def __init__(
        self,
        estimator: nn.Module,
        prior: Distribution | Callable[[Tensor], Distribution],
        manifold: Manifold | None = None,
        device: torch.device | str | None = None,
    ) -> None:
        if not isinstance(estimator, nn.Module):
            raise ValueError(f"estimator must be an nn.Module, got {type(estimator).__name__}")
        if not isinstance(prior, Distribution) and not is_conditional_prior(prior):
            raise ValueError(
                f"prior must be a Distribution or a callable context -> Distribution, got "
                f"{type(prior).__name__}"
            )
        manifold = manifold if manifold is not None else getattr(estimator, "manifold", None)
        if not isinstance(manifold, Manifold):
            raise ValueError("manifold must be a Manifold (or the estimator must carry one)")
        if isinstance(prior, Distribution) and tuple(prior.event_shape) != (manifold.D,):
            raise ValueError(
                f"prior has event_shape {tuple(prior.event_shape)} but the manifold {manifold!r} "
                f"has points of size {manifold.D}"
            )
        if device is not None:
            estimator = estimator.to(torch.device(device))
        self.estimator = estimator.eval()
        self.prior = prior
        self.manifold = manifold
        self.conditional = not isinstance(prior, Distribution)
        self.default_x: Tensor | None = None
        self.default_context: Tensor | None = None

    def __repr__(self) -> str:
        return (
            f"ManifoldPosterior(manifold={self.manifold!r}, estimator="
            f"{type(self.estimator).__name__}, conditional_prior={self.conditional})"
        )

    # ---- observations ------------------------------------------------------------------------
    def set_default_x(self, x: Tensor, context: Tensor | None = None) -> ManifoldPosterior:
        """Store x (and context) used when a method is called without them; returns self."""
        self.default_x, self.default_context = self._single(x, context)
        return self

    @property
    def _device(self) -> torch.device:
        p = next(self.estimator.parameters(), None)
        return p.device if p is not None else torch.device("cpu")

    def _batch_one(self, value: Tensor, shape: Sequence[int] | None, name: str) -> Tensor:
        value = torch.as_tensor(value, dtype=torch.float32, device=self._device)
        if not torch.isfinite(value).all():
            bad = int((~torch.isfinite(value)).sum())
            raise ValueError(
                f"{name} has {bad} non-finite entr{'y' if bad == 1 else 'ies'} (NaN or inf): "
                f"the posterior is undefined there; check the observation"
            )
        if shape is not None:
            shape = tuple(shape)
            if tuple(value.shape) == shape:
                return value.unsqueeze(0)
            if tuple(value.shape) == (1, *shape):
                return value
            raise ValueError(
                f"{name} must be one observation of shape {shape} (or (1, *{shape})), got "
                f"{tuple(value.shape)}; evaluate several observations one at a time"
            )
        return value if value.dim() >= 2 and value.shape[0] == 1 else value.unsqueeze(0)

    def _single(self, x: Tensor | None, context: Tensor | None) -> tuple[Tensor, Tensor | None]:
        if x is None:
            if self.default_x is None:
                raise ValueError("x is None and no default x is set: pass x or set_default_x(x)")
            x, context = self.default_x, self.default_context if context is None else context
            xb = x
        else:
            xb = self._batch_one(x, getattr(self.estimator, "x_shape", None), "x")
        cb = None
        if context is not None:
            cb = self._batch_one(context, getattr(self.estimator, "context_shape", None), "context")
        if self.conditional and cb is None:
            raise ValueError("the prior is conditional p(theta | context): pass context")
        return xb, cb

    # ---- densities ---------------------------------------------------------------------------
    def prior_at(self, context: Tensor | None = None) -> Distribution:
        """The prior distribution for one context (event_shape (D,)); context (C,) or (1, *C)."""
        if not self.conditional:
            return self.prior  # type: ignore[return-value]
        if context is None:
            raise ValueError("the prior is conditional p(theta | context): pass context")
        cb = self._batch_one(context, getattr(self.estimator, "context_shape", None), "context")
        return check_conditional_prior(self.prior, cb)  # type: ignore[arg-type]

    def _log_ratio_fn(self, xb: Tensor, cb: Tensor | None) -> Callable[[Tensor], Tensor]:
        est = self.estimator
        if hasattr(est, "embed") and hasattr(est, "log_ratio_given"):
            with torch.no_grad():
                emb = est.embed(xb, cb)
            return est.log_ratio_given(emb)

        def full(theta: Tensor) -> Tensor:
            n = theta.shape[0]
            xs = xb.expand(n, *xb.shape[1:])
            cs = None if cb is None else cb.expand(n, *cb.shape[1:])
            return est(theta, xs, cs)

        return full

    def potential(
        self, x: Tensor | None = None, context: Tensor | None = None, prior: bool = True
    ) -> Callable[[Tensor], Tensor]:
        """The function theta (N, D) -> log r (+ log prior) (N,) for one observation.

        The observation is embedded once, here; the returned function is differentiable in
        theta. With ``prior=False`` it is the log likelihood ratio alone (for the MLE).
        """
        xb, cb = self._single(x, context)
        log_ratio = self._log_ratio_fn(xb, cb)
        return self._with_prior(log_ratio, cb) if prior else log_ratio

    def _with_prior(
        self, log_ratio: Callable[[Tensor], Tensor], cb: Tensor | None, checked: bool = True
    ) -> Callable[[Tensor], Tensor]:
        """log r + log p; ``checked=False`` skips the support check (for iterates that stay on
        the manifold and in the prior's box by construction: MAP's projected steps)."""
        dist = self._prior_dist(cb)
        if checked:
            prior_log_prob = support_safe_log_prob(dist)
        else:
            prior_log_prob = without_validation(dist).log_prob
        prior_log_prob = on_device(prior_log_prob, distribution_device(dist))

        def log_post(theta: Tensor) -> Tensor:
            return log_ratio(theta) + prior_log_prob(theta)

        return log_post

    def _prior_dist(self, cb: Tensor | None) -> Distribution:
        if not self.conditional:
            return self.prior  # type: ignore[return-value]
        return check_conditional_prior(self.prior, cb)  # type: ignore[arg-type]

    def _flat_theta(self, theta: Tensor) -> tuple[Tensor, torch.Size]:
        theta = torch.as_tensor(theta, dtype=torch.float32, device=self._device)
        if theta.dim() == 0 or theta.shape[-1] != self.manifold.D:
            raise ValueError(
                f"theta must have shape (*batch, {self.manifold.D}), got {tuple(theta.shape)}"
            )
        flat = theta.reshape(-1, self.manifold.D)
        if len(flat):
            self.manifold.check(flat, "theta")
        return flat, theta.shape[:-1]

    def log_prob(
        self, theta: Tensor, x: Tensor | None = None, context: Tensor | None = None
    ) -> Tensor:
        """Unnormalised log posterior log r(theta, x | c) + log p(theta | c).

        Args:
            theta: parameters of shape (*S, D).
            x: one observation (x_shape or (1, *x_shape)); the default x when None.
            context: its context, if any.

        Returns:
            Shape (*S,), without gradients.
        """
        flat, batch = self._flat_theta(theta)
        return evaluate_in_chunks(self.potential(x, context), flat).reshape(batch)

    def log_ratio(
        self, theta: Tensor, x: Tensor | None = None, context: Tensor | None = None
    ) -> Tensor:
        """log r(theta, x | c), shape (*S,) for theta (*S, D), without gradients."""
        flat, batch = self._flat_theta(theta)
        return evaluate_in_chunks(self.potential(x, context, prior=False), flat).reshape(batch)

    # ---- MAP ---------------------------------------------------------------------------------
    def map(
        self,
        x: Tensor | None = None,
        context: Tensor | None = None,
        num_init_samples: int = 1000,
        num_to_optimize: int = 10,
        num_iter: int = 300,
        learning_rate: float | Sequence[float] = 0.01,
        prior: bool = True,
        optimizer: str = "adam",
        seed: int | None = None,
        return_result: bool = False,
        backend: str = "block",
        stop: Stopping | None = None,
    ) -> Tensor | MAPResult:
        """MAP (or, with ``prior=False``, maximum-likelihood) estimate on the manifold.

        Draws ``num_init_samples`` points from the prior, scores them once, optimises the
        ``num_to_optimize`` best for ``num_iter`` Riemannian steps (one step size per manifold
        factor, e.g. ``(0.008, 0.005)`` for R^3 x S^3) and returns the best point found.
        Where the prior is uniform on a box over a Euclidean factor (``UniformBox``, sbi's
        ``BoxUniform``, alone or inside a ``ProductDistribution``; for a conditional prior the
        box of this context), every step is projected onto that box
        (:func:`~sbi_manifold.inference.map.support_box`), so a maximiser on the box's boundary
        is reached. The MLE is taken over the same support: the ratio estimator is only trained
        where the prior puts mass.

        Args:
            x, context: the observation (default x when None) and its context.
            num_init_samples: number of prior draws scored.
            num_to_optimize: number of best draws optimised together (the paper keeps the
                single best; a few more guard against a poor basin at little cost).
            num_iter: number of gradient steps.
            learning_rate: step size, or one per factor.
            prior: include log p(theta | c) (MAP); False gives the MLE.
            optimizer: ``"adam"`` (Riemannian Adam) or ``"sgd"`` (the paper's plain steps).
            seed: seed for the prior draws.
            return_result: return the full :class:`~sbi_manifold.inference.map.MAPResult`.
            backend: ``"block"`` or ``"geoopt"`` (geoopt's optimisers; see
                :mod:`~sbi_manifold.inference.map` for the measured speed of each).
            stop: end the steps early once no start gains more than ``stop.tolerance`` in
                ``stop.patience`` steps (:class:`~sbi_manifold.inference.map.Stopping`);
                None: all ``num_iter`` steps.

        Returns:
            The estimate, shape (D,), on the manifold to 1e-6 and in the prior's box (or the
            MAPResult).
        """
        if num_init_samples < 1:
            raise ValueError(f"num_init_samples must be >= 1, got {num_init_samples}")
        xb, cb = self._single(x, context)
        with seeded(seed):
            init = self._sample_prior(cb, num_init_samples)
        log_ratio = self._log_ratio_fn(xb, cb)
        objective = self._with_prior(log_ratio, cb, checked=False) if prior else log_ratio
        bounds = self._prior_box(cb)
        result = riemannian_map(
            objective,
            self.manifold,
            init,
            num_to_optimize=num_to_optimize,
            num_iter=num_iter,
            learning_rate=learning_rate,
            optimizer=optimizer,
            bounds=bounds,
            backend=backend,
            stop=stop,
        )
        return result if return_result else result.point

    def _prior_box(self, cb: Tensor | None) -> tuple[Tensor, Tensor] | None:
        """The (D,) bounds of the prior's box for one context (see ``support_box``), or None."""
        box = support_box(self._prior_dist(cb), self.manifold)
        if box is None:
            return None
        low, high = (b.reshape(-1, self.manifold.D).to(self._device) for b in box)
        if low.shape[0] != 1:
            raise ValueError(
                f"the prior for one context must have a single batch element, got batch shape "
                f"{tuple(box[0].shape[:-1])}"
            )
        return low[0], high[0]

    def _sample_prior(self, cb: Tensor | None, n: int) -> Tensor:
        with torch.no_grad():
            draws = self._prior_dist(cb).sample((n,))
        return draws.reshape(n, self.manifold.D).to(self._device, torch.float32)

    # ---- sampling ----------------------------------------------------------------------------
    def sample(
        self,
        sample_shape: Sequence[int] | torch.Size | int = (),
        x: Tensor | None = None,
        context: Tensor | None = None,
        method: str = "sir",
        seed: int | None = None,
        oversampling_factor: int = 32,
        num_chains: int = 100,
        warmup: int = 100,
        thin: int = 3,
        mcmc_method: str = "rw",
        step_size: float | Sequence[float] | None = None,
        return_info: bool = False,
    ) -> Tensor | tuple[Tensor, SIRResult | MCMCResult]:
        """Posterior samples on the manifold.

        Args:
            sample_shape: shape of the sample batch; the result is (*sample_shape, D).
            x, context: the observation (default x when None) and its context.
            method: ``"sir"`` (importance resampling of prior draws, weights r) or ``"mcmc"``
                (batched chains started from SIR draws; see ``mcmc_method``).
            seed: seed for every random draw of the call.
            oversampling_factor: SIR draws this many prior proposals per sample (and at least
                1000 proposals to start the MCMC chains).
            num_chains, warmup, thin, step_size: MCMC settings (see
                :func:`~sbi_manifold.inference.mcmc.metropolis`); the chains start from SIR
                draws, close to the posterior already, so a short warm-up suffices (tested
                against the exact posteriors in ``tests/test_mcmc.py``).
            mcmc_method: ``"rw"`` (geodesic random-walk Metropolis) or ``"mala"``.
            return_info: also return the SIRResult (with its effective sample size) or the
                MCMCResult (with acceptance rates).
        """
        shape = sample_shape_of(sample_shape)
        n = int(shape.numel())
        if method not in ("sir", "mcmc"):
            raise ValueError(f"method must be 'sir' or 'mcmc', got {method!r}")
        if oversampling_factor < 1:
            raise ValueError(f"oversampling_factor must be >= 1, got {oversampling_factor}")
        xb, cb = self._single(x, context)
        if n == 0:
            empty = torch.empty(*shape, self.manifold.D, device=self._device)
            return (empty, None) if return_info else empty  # type: ignore[return-value]
        log_ratio = self._log_ratio_fn(xb, cb)
        with seeded(seed):
            if method == "sir":
                proposals = self._sample_prior(cb, oversampling_factor * n)
                info: SIRResult | MCMCResult = sir(log_ratio, proposals, n)
            else:
                if num_chains < 1:
                    raise ValueError(f"num_chains must be >= 1, got {num_chains}")
                proposals = self._sample_prior(cb, max(1000, oversampling_factor * num_chains))
                init = sir(log_ratio, proposals, num_chains).samples
                info = metropolis(
                    self._with_prior(log_ratio, cb),
                    self.manifold,
                    init,
                    num_samples=n,
                    warmup=warmup,
                    thin=thin,
                    method=mcmc_method,
                    step_size=step_size,
                )
        samples = self.manifold.projx(info.samples).reshape(*shape, self.manifold.D)
        return (samples, info) if return_info else samples
