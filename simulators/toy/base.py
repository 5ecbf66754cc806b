r"""The interface shared by the toy tasks with closed-form posteriors.

A task is a prior :math:`p(\theta)` on a manifold, a simulator :math:`x \sim p(x \mid \theta)`
(the library's simulator protocol, :class:`sbi_manifold.simulator.Simulator`: ``manifold``,
``prior``, ``sample_contexts``, ``simulate_batch``) and, because both are simple, the exact
log-likelihood :math:`\log p(x \mid \theta)` (differentiable, in torch), hence the unnormalised
log posterior :math:`\log p(x \mid \theta) + \log p(\theta)`, exact reference posterior samples
and the posterior mode. The log-likelihood differs from the true log ratio :math:`\log p(x \mid
\theta) - \log p(x)` by a constant in :math:`\theta`, so it can stand in for a perfectly trained
ratio estimator when testing MAP, sampling and diagnostics.

Simulators work in numpy float64 and hand out float32 tensors.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np
import torch
from torch import Tensor
from torch.distributions import Distribution

from sbi_manifold.distributions.support import support_safe_log_prob
from sbi_manifold.manifolds import Manifold
from sbi_manifold.utils.random import as_numpy_rng as as_rng

__all__ = ["ToyTask"]


class ToyTask(ABC):
    """A simulator on a manifold with an exact posterior.

    Attributes:
        name: short task name.
        manifold: the parameter manifold (points of shape (..., D)).
        x_shape: event shape of one observation.
    """

    name: str
    manifold: Manifold
    x_shape: tuple[int, ...]

    # ---- to implement ------------------------------------------------------------------------
    @property
    @abstractmethod
    def prior(self) -> Distribution:
        """The prior as an sbi_manifold distribution, event_shape (D,)."""

    @abstractmethod
    def _sample_prior(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """n prior draws (n, D), float64."""

    @abstractmethod
    def _simulate(self, theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Observations (n, *x_shape) for parameters theta (n, D), float64."""

    @abstractmethod
    def log_likelihood(self, theta: Tensor, x: Tensor) -> Tensor:
        """log p(x | theta), shape broadcast(S, B), differentiable in theta.

        Args:
            theta: parameters of shape (*S, D).
            x: observations of shape (*B, *x_shape).
        """

    @abstractmethod
    def _reference(self, x: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
        """n exact posterior draws (n, D) for one observation x (x_shape,)."""

    @abstractmethod
    def posterior_mode(self, x: Tensor) -> Tensor:
        """The posterior mode (D,) for one observation x of shape x_shape."""

    # ---- shared ------------------------------------------------------------------------------
    def sample_prior(self, n: int, seed: int | np.random.Generator | None = None) -> Tensor:
        """n prior draws, float32 tensor of shape (n, D)."""
        _check_count(n, "n")
        return torch.as_tensor(self._sample_prior(n, as_rng(seed)), dtype=torch.float32)

    def simulator(self, theta: Tensor, seed: int | np.random.Generator | None = None) -> Tensor:
        """Simulate one observation per parameter.

        Args:
            theta: parameters of shape (n, D) or (D,).
            seed: an int, a numpy Generator, or None.

        Returns:
            Observations, float32 tensor of shape (n, *x_shape) (or x_shape for a single theta).
        """
        t = torch.as_tensor(theta, dtype=torch.float64)
        single = t.dim() == 1
        t = t.reshape(-1, self.manifold.D) if single else t
        if t.dim() != 2:
            raise ValueError(f"theta must have shape (n, {self.manifold.D}), got {tuple(t.shape)}")
        self.manifold.check(t, name="theta")
        x = self._simulate(t.numpy(), as_rng(seed))
        out = torch.as_tensor(x, dtype=torch.float32)
        return out[0] if single else out

    # ---- the simulator protocol (sbi_manifold.simulator.Simulator) --------------------------
    #: No learned embedding of x: the observations are small vectors.
    embedding_net = None

    def sample_contexts(self, num: int, seed: int | None = None) -> None:
        """None: a toy task has no context (its prior is p(theta))."""
        return None

    def simulate_batch(
        self,
        theta: Tensor,
        context: Tensor | None = None,
        context_index: Tensor | None = None,
        seed: int | np.random.Generator | None = None,
    ) -> Tensor:
        """:meth:`simulator` on a batch ``theta (n, D)``; a toy task takes no context."""
        if context is not None or context_index is not None:
            raise ValueError(f"the {self.name} task has no context; pass context=None")
        return self.simulator(theta, seed)

    def sample_joint(
        self, n: int, seed: int | np.random.Generator | None = None
    ) -> tuple[Tensor, Tensor]:
        """(theta (n, D), x (n, *x_shape)) from the joint p(theta) p(x | theta)."""
        rng = as_rng(seed)
        theta = self.sample_prior(n, rng)
        return theta, self.simulator(theta, rng)

    def log_posterior(self, theta: Tensor, x: Tensor) -> Tensor:
        """Unnormalised log p(theta | x) = log p(x | theta) + log p(theta), shape (*S,).

        -inf where theta lies outside the prior's support.
        """
        prior = self.prior
        flat = theta.reshape(-1, self.manifold.D)
        log_prior = support_safe_log_prob(prior)(flat.to(torch.float32)).to(theta.dtype)
        return self.log_likelihood(theta, x) + log_prior.reshape(theta.shape[:-1])

    def reference_posterior(
        self, x: Tensor, n: int, seed: int | np.random.Generator | None = None
    ) -> Tensor:
        """n exact posterior draws (n, D), float32, for one observation x of shape x_shape."""
        _check_count(n, "n")
        x = torch.as_tensor(x, dtype=torch.float64)
        if tuple(x.shape) != tuple(self.x_shape):
            raise ValueError(f"x must have shape {self.x_shape}, got {tuple(x.shape)}")
        return torch.as_tensor(self._reference(x.numpy(), n, as_rng(seed)), dtype=torch.float32)


def _check_count(n: int, name: str) -> None:
    if not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"{name} must be a positive int, got {n!r}")
