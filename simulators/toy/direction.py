r"""Task (a): a direction on the sphere :math:`S^2` observed through power-spherical noise.

.. math::

    \theta \sim p(\theta), \qquad x \mid \theta \sim \mathrm{PS}(\theta, \kappa), \qquad
    p(x \mid \theta) = C(\kappa) (1 + \theta^\top x)^\kappa .

The likelihood is symmetric in :math:`\theta` and :math:`x`, so with the uniform prior the
posterior is exactly :math:`\mathrm{PS}(x, \kappa)`, with its mode at :math:`x`. With an
informative prior :math:`\mathrm{PS}(\mu_0, \kappa_0)` the posterior is
:math:`\propto (1 + \theta^\top x)^\kappa (1 + \theta^\top \mu_0)^{\kappa_0}`: its mode lies on the
shorter great-circle arc from :math:`x` to :math:`\mu_0` (found by a 1-D search), and exact
samples come by rejection from :math:`\mathrm{PS}(x, \kappa)` with acceptance probability
:math:`((1 + \theta^\top \mu_0) / 2)^{\kappa_0}`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from scipy.optimize import minimize_scalar
from torch import Tensor
from torch.distributions import Distribution

from sbi_manifold.manifolds import Sphere
from simulators.toy.base import ToyTask
from simulators.toy.geometry import (
    power_spherical_log_normalizer,
    power_spherical_sample,
    uniform_sphere,
)

__all__ = ["DirectionTask"]


class DirectionTask(ToyTask):
    """A direction on S^2 observed once through power-spherical noise.

    Args:
        concentration: the likelihood's concentration kappa > 0.
        prior_mean: unit vector (3,) of an informative PowerSpherical prior, or None for the
            uniform prior on S^2.
        prior_concentration: the prior's concentration kappa_0 >= 0 (used with prior_mean).
    """

    name = "direction"
    x_shape = (3,)

    def __init__(
        self,
        concentration: float = 10.0,
        prior_mean: Sequence[float] | None = None,
        prior_concentration: float = 0.0,
    ) -> None:
        if not concentration > 0:
            raise ValueError(f"concentration must be > 0, got {concentration}")
        if prior_concentration < 0:
            raise ValueError(f"prior_concentration must be >= 0, got {prior_concentration}")
        self.manifold = Sphere(2)
        self.concentration = float(concentration)
        self.prior_concentration = float(prior_concentration) if prior_mean is not None else 0.0
        self.prior_mean = None
        if prior_mean is not None:
            mu = np.asarray(prior_mean, dtype=np.float64)
            if mu.shape != (3,) or not np.isclose(np.linalg.norm(mu), 1.0, atol=1e-6):
                raise ValueError(f"prior_mean must be a unit vector of shape (3,), got {mu}")
            self.prior_mean = mu
        self._log_c = power_spherical_log_normalizer(3, self.concentration)

    @property
    def informative(self) -> bool:
        """Whether the prior is an informative PowerSpherical (not uniform)."""
        return self.prior_mean is not None and self.prior_concentration > 0

    @property
    def prior(self) -> Distribution:
        from sbi_manifold.distributions import HypersphericalUniform, PowerSpherical

        if not self.informative:
            return HypersphericalUniform(3)
        loc = torch.as_tensor(self.prior_mean, dtype=torch.float32)
        return PowerSpherical(loc, torch.tensor(self.prior_concentration))

    def _sample_prior(self, n: int, rng: np.random.Generator) -> np.ndarray:
        if not self.informative:
            return uniform_sphere(n, 3, rng)
        mu = np.repeat(self.prior_mean[None], n, axis=0)
        return power_spherical_sample(mu, self.prior_concentration, rng)

    def _simulate(self, theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        theta = theta / np.linalg.norm(theta, axis=-1, keepdims=True)
        return power_spherical_sample(theta, self.concentration, rng)

    def log_likelihood(self, theta: Tensor, x: Tensor) -> Tensor:
        # The clamp keeps log1p and its gradient finite at the antipode theta = -x.
        t = (theta * x.to(theta.dtype)).sum(-1).clamp(min=-1.0 + 1e-6)
        return self._log_c + self.concentration * torch.log1p(t)

    def _reference(self, x: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
        x = x / np.linalg.norm(x)
        if not self.informative:
            return power_spherical_sample(np.repeat(x[None], n, axis=0), self.concentration, rng)
        out = np.empty((0, 3))
        while len(out) < n:
            m = max(4 * (n - len(out)), 256)
            prop = power_spherical_sample(np.repeat(x[None], m, axis=0), self.concentration, rng)
            log_acc = self.prior_concentration * np.log1p(prop @ self.prior_mean) - (
                self.prior_concentration * math.log(2.0)
            )
            out = np.concatenate([out, prop[np.log(rng.uniform(size=m)) < log_acc]], axis=0)
        return out[:n]

    def posterior_mode(self, x: Tensor) -> Tensor:
        x = np.asarray(torch.as_tensor(x, dtype=torch.float64))
        x = x / np.linalg.norm(x)
        if not self.informative:
            return torch.as_tensor(x, dtype=torch.float32)
        mu = self.prior_mean
        gamma = float(np.arccos(np.clip(x @ mu, -1.0, 1.0)))
        if gamma < 1e-9:
            return torch.as_tensor(x, dtype=torch.float32)
        k, k0 = self.concentration, self.prior_concentration

        def neg_log_post(a: float) -> float:
            return -(k * math.log1p(math.cos(a)) + k0 * math.log1p(math.cos(gamma - a)))

        a = minimize_scalar(
            neg_log_post, bounds=(0.0, gamma), method="bounded", options={"xatol": 1e-10}
        ).x
        # Point at angle a from x along the great circle towards mu.
        ortho = mu - (x @ mu) * x
        ortho = ortho / np.linalg.norm(ortho)
        mode = math.cos(a) * x + math.sin(a) * ortho
        return torch.as_tensor(mode, dtype=torch.float32)
