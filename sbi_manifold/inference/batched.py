r"""Many observations at once: batched log densities, SIR samples and MAP, vectorised.

Amortisation makes the posterior for a new observation cheap; these methods make it cheap for
a *batch* :math:`x_1, \dots, x_B` too, by embedding the B observations once and evaluating
the ratio head on tensors of shape ``(..., B, D)`` against embeddings ``(B, E)`` (the
estimator protocol broadcasts leading shapes), with no Python loop over observations:

- :meth:`~BatchedPosterior.log_prob_batched`: :math:`\log \hat r(\theta_{sb}, x_b) + \log
  p(\theta_{sb} \mid c_b)` for ``theta (*S, B, D)``, shape ``(*S, B)`` (sbi's convention);
- :meth:`~BatchedPosterior.sample_batched`: sampling-importance-resampling per observation
  (``M`` prior proposals each, weights :math:`\hat r`, one ``torch.multinomial`` over the B
  rows), shape ``(*sample_shape, B, D)``;
- :meth:`~BatchedPosterior.map_batched`: the MAP protocol of
  :func:`~sbi_manifold.inference.map.riemannian_map` for all B problems in the same steps,
  shape ``(B, D)``.

:func:`~sbi_manifold.diagnostics.expected_coverage` uses the first two.
"""

from __future__ import annotations

import operator
from collections.abc import Callable, Sequence

import torch
from torch import Tensor

from sbi_manifold.distributions.support import support_box
from sbi_manifold.inference.map import MAPResult, Stopping, evaluate_in_chunks, riemannian_map
from sbi_manifold.utils.random import seeded

__all__ = ["BatchedPosterior", "sample_shape_of"]


def sample_shape_of(sample_shape: Sequence[int] | torch.Size | int) -> torch.Size:
    """A torch.Size from an int or a sequence of non-negative ints, or a ValueError."""
    values = [sample_shape] if isinstance(sample_shape, int) else sample_shape
    try:
        shape = [operator.index(s) for s in values]  # 2.5 is refused, not truncated to 2
    except (TypeError, ValueError) as err:
        raise ValueError(
            f"sample_shape must be an int or a sequence of ints, got {sample_shape!r}"
        ) from err
    if any(s < 0 for s in shape) or any(isinstance(s, bool) for s in values):
        raise ValueError(f"sample_shape must hold non-negative ints, got {sample_shape!r}")
    return torch.Size(shape)


class BatchedPosterior:
    """Batched forms of :class:`~sbi_manifold.inference.posterior.ManifoldPosterior`'s methods
    (a mixin: it relies on the posterior's estimator, prior, manifold and helpers)."""

    # ---- observations ------------------------------------------------------------------------
    def _many(self, value: Tensor, shape: Sequence[int] | None, name: str) -> Tensor:
        """value (B, *shape) on the posterior's device, finite, or a ValueError."""
        value = torch.as_tensor(value, dtype=torch.float32, device=self._device)
        if not torch.isfinite(value).all():
            rows = ~torch.isfinite(value.reshape(len(value), -1)).all(-1) if value.dim() else None
            first = int(torch.nonzero(rows)[0]) if rows is not None and rows.any() else 0
            raise ValueError(
                f"{name} has non-finite entries (NaN or inf), first in observation {first}"
            )
        if shape is not None and (value.dim() < 1 or tuple(value.shape[1:]) != tuple(shape)):
            raise ValueError(
                f"{name} must be a batch of shape (B, *{tuple(shape)}), got {tuple(value.shape)}"
            )
        if value.dim() < 2 and shape is None:
            raise ValueError(f"{name} must be a batch of shape (B, ...), got {tuple(value.shape)}")
        if len(value) == 0:
            raise ValueError(f"{name} holds no observations (first dimension 0)")
        return value

    def _batch(self, x: Tensor, context: Tensor | None) -> tuple[Tensor, Tensor | None]:
        xb = self._many(x, getattr(self.estimator, "x_shape", None), "x")
        cb = None
        if context is not None:
            cb = self._many(context, getattr(self.estimator, "context_shape", None), "context")
            if len(cb) != len(xb):
                raise ValueError(
                    f"x and context must hold as many rows, got {len(xb)} and {len(cb)}"
                )
        if self.conditional and cb is None:
            raise ValueError("the prior is conditional p(theta | context): pass context")
        return xb, cb

    # ---- densities ---------------------------------------------------------------------------
    def _batched_log_ratio(self, xb: Tensor, cb: Tensor | None) -> Callable[[Tensor], Tensor]:
        """theta (*S, B, D) -> log r (*S, B), each column against its own observation."""
        est = self.estimator
        if hasattr(est, "embed") and hasattr(est, "log_ratio_given"):
            with torch.no_grad():
                emb = est.embed(xb, cb)
            return est.log_ratio_given(emb)

        def full(theta: Tensor) -> Tensor:
            lead = theta.shape[:-1]
            xs = xb.expand(*lead, *xb.shape[1:]).reshape(-1, *xb.shape[1:])
            cs = None if cb is None else cb.expand(*lead, *cb.shape[1:]).reshape(-1, *cb.shape[1:])
            return est(theta.reshape(-1, theta.shape[-1]), xs, cs).reshape(lead)

        return full

    def _batched_potential(
        self, xb: Tensor, cb: Tensor | None, prior: bool = True, checked: bool = True
    ) -> Callable[[Tensor], Tensor]:
        log_ratio = self._batched_log_ratio(xb, cb)
        return self._with_prior(log_ratio, cb, checked=checked) if prior else log_ratio

    def log_prob_batched(
        self,
        theta: Tensor,
        x: Tensor,
        context: Tensor | None = None,
        prior: bool = True,
    ) -> Tensor:
        """Unnormalised log posteriors for a batch of observations, without gradients.

        Args:
            theta: parameters of shape (*S, B, D): column b is evaluated under x[b].
            x: observations of shape (B, *x_shape).
            context: contexts of shape (B, *context_shape), if any.
            prior: include log p(theta | c); False gives log r alone.

        Returns:
            Shape (*S, B).
        """
        xb, cb = self._batch(x, context)
        theta = torch.as_tensor(theta, dtype=torch.float32, device=self._device)
        if theta.dim() < 2 or theta.shape[-1] != self.manifold.D or theta.shape[-2] != len(xb):
            raise ValueError(
                f"theta must have shape (*S, {len(xb)}, {self.manifold.D}) for {len(xb)} "
                f"observations, got {tuple(theta.shape)}"
            )
        if theta.numel():
            self.manifold.check(theta.reshape(-1, self.manifold.D), "theta")
        flat = theta.reshape(-1, len(xb), self.manifold.D)
        fn = self._batched_potential(xb, cb, prior)
        return evaluate_in_chunks(fn, flat, chunk=max(1, 65536 // len(xb))).reshape(
            theta.shape[:-1]
        )

    # ---- sampling ----------------------------------------------------------------------------
    def _sample_prior_many(self, cb: Tensor | None, n: int, b: int) -> Tensor:
        """n prior draws per observation, shape (n, B, D), on the posterior's device."""
        with torch.no_grad():
            if self.conditional:
                draws = self._prior_dist(cb).sample((n,))
            else:
                draws = self.prior.sample((n, b))
        return draws.reshape(n, b, self.manifold.D).to(self._device, torch.float32)

    def sample_batched(
        self,
        sample_shape: Sequence[int] | torch.Size | int,
        x: Tensor,
        context: Tensor | None = None,
        seed: int | None = None,
        oversampling_factor: int = 32,
    ) -> Tensor:
        r"""Posterior samples for a batch of observations by importance resampling.

        For each observation :math:`x_b`, :math:`M = ` ``oversampling_factor`` :math:`\times n`
        prior draws are weighted by :math:`\hat r(\theta, x_b)` and :math:`n` of them resampled
        with replacement (as :meth:`sample` with ``method="sir"``, for all B at once).

        Args:
            sample_shape: the per-observation sample shape; :math:`n` = its number of elements.
            x: observations (B, *x_shape); context: (B, *context_shape), if any.
            seed: seed of every random draw of the call.
            oversampling_factor: proposals per sample.

        Returns:
            Samples on the manifold, shape (*sample_shape, B, D).
        """
        shape = sample_shape_of(sample_shape)
        n = int(shape.numel())
        if oversampling_factor < 1:
            raise ValueError(f"oversampling_factor must be >= 1, got {oversampling_factor}")
        xb, cb = self._batch(x, context)
        b = len(xb)
        if n == 0:
            return torch.empty(*shape, b, self.manifold.D, device=self._device)
        log_ratio = self._batched_log_ratio(xb, cb)
        with seeded(seed, devices=[self._device]):
            proposals = self._sample_prior_many(cb, oversampling_factor * n, b)
            logw = evaluate_in_chunks(log_ratio, proposals, chunk=max(1, 65536 // b))
            logw = torch.where(torch.isnan(logw), torch.full_like(logw, -torch.inf), logw)
            dead = ~torch.isfinite(logw).any(0)
            if dead.any():
                raise ValueError(
                    f"every proposal has weight 0 (log r -inf or NaN) for observation "
                    f"{int(torch.nonzero(dead)[0])}"
                )
            weights = torch.softmax(logw.double(), 0).T  # (B, M)
            idx = torch.multinomial(weights, n, replacement=True)  # (B, n)
        samples = proposals[idx.T, torch.arange(b, device=idx.device)]  # (n, B, D)
        return self.manifold.projx(samples).reshape(*shape, b, self.manifold.D)

    # ---- MAP ---------------------------------------------------------------------------------
    def map_batched(
        self,
        x: Tensor,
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
        """MAP (or MLE) estimates for a batch of observations, optimised in the same steps.

        Arguments as in :meth:`map`, with ``x`` of shape (B, *x_shape) and ``context`` of
        shape (B, *context_shape); each observation gets its own prior draws, its own box (for
        a conditional prior) and its own best start.

        Returns:
            Estimates of shape (B, D) (or the batched
            :class:`~sbi_manifold.inference.map.MAPResult`).
        """
        if num_init_samples < 1:
            raise ValueError(f"num_init_samples must be >= 1, got {num_init_samples}")
        xb, cb = self._batch(x, context)
        b = len(xb)
        with seeded(seed, devices=[self._device]):
            init = self._sample_prior_many(cb, num_init_samples, b).transpose(0, 1)
        fn = self._batched_potential(xb, cb, prior, checked=False)

        def objective(theta: Tensor) -> Tensor:  # (B, K, D) -> (B, K)
            return fn(theta.transpose(0, 1)).transpose(0, 1)

        result = riemannian_map(
            objective,
            self.manifold,
            init,
            num_to_optimize=num_to_optimize,
            num_iter=num_iter,
            learning_rate=learning_rate,
            optimizer=optimizer,
            bounds=self._prior_box_many(cb, b),
            backend=backend,
            stop=stop,
        )
        return result if return_result else result.point

    def _prior_box_many(self, cb: Tensor | None, b: int) -> tuple[Tensor, Tensor] | None:
        """The prior's box per observation, shape (B, 1, D) (or (D,) when shared), or None."""
        box = support_box(self._prior_dist(cb), self.manifold)
        if box is None:
            return None
        low, high = (t.to(self._device) for t in box)
        if low.dim() == 1:
            return low, high
        return low.reshape(b, 1, -1), high.reshape(b, 1, -1)
