r"""Task (c): a rigid pose in :math:`\mathbb{R}^3 \times S^3` observed through noisy markers.

A body carries markers at fixed positions :math:`v_1, \dots, v_K` in its own frame. Its pose is a
position :math:`p` (uniform in the box :math:`[-b, b]^3`) and a unit quaternion :math:`q`
(uniform); the markers are observed in the world frame with Gaussian noise,

.. math::

    m_k = p + R(q) v_k + \sigma \varepsilon_k, \qquad \varepsilon_k \sim \mathcal{N}(0, I_3).

Write :math:`\bar m, \bar v` for the marker means. Ignoring the box, integrating :math:`p` out of
the Gaussian gives a Bingham marginal :math:`p(q \mid m) \propto \exp(q^\top A q)` with
:math:`A = \sigma^{-2} \sum_k K(m_k - \bar m, v_k - \bar v)` and, given :math:`q`, the Gaussian
:math:`p \mid q, m \sim \mathcal{N}(\bar m - R(q) \bar v, \sigma^2 / K \, I_3)`. The box prior
truncates that joint posterior to :math:`p \in [-b, b]^3`, so exact reference samples are the
joint draws whose position falls in the box (rejection). Position and orientation are coupled
whenever :math:`\bar v \neq 0`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from scipy.optimize import minimize
from torch import Tensor
from torch.distributions import Distribution

from sbi_manifold.manifolds import Euclidean, Product, Quaternion
from sbi_manifold.rotations import quaternion_to_matrix
from simulators.toy.base import ToyTask
from simulators.toy.geometry import (
    bingham_sample,
    rotation_form,
    uniform_sphere,
)

__all__ = ["PoseTask"]


class PoseTask(ToyTask):
    """A pose (position, quaternion) observed through K noisy world-frame marker positions.

    Args:
        noise: the marker noise standard deviation sigma > 0.
        markers: marker positions in the body frame, shape (K, 3), K >= 3 not collinear.
        box: half-width b > 0 of the uniform position prior [-b, b]^3.

    Points are (x, y, z, qw, qx, qy, qz); observations are flat, x_shape = (3 K,).
    """

    name = "pose"

    def __init__(
        self,
        noise: float = 0.1,
        markers: Sequence[Sequence[float]] = ((0.4, 0.0, 0.0), (0.0, 0.4, 0.0), (0.0, 0.0, 0.4)),
        box: float = 1.0,
    ) -> None:
        if not noise > 0:
            raise ValueError(f"noise must be > 0, got {noise}")
        if not box > 0:
            raise ValueError(f"box must be > 0, got {box}")
        v = np.asarray(markers, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 3:
            raise ValueError(f"markers must have shape (K, 3) with K >= 3, got {v.shape}")
        self.manifold = Product(Euclidean(3), Quaternion())
        self.noise = float(noise)
        self.markers = v
        self.box = float(box)
        self.x_shape = (3 * len(v),)

    @property
    def prior(self) -> Distribution:
        from sbi_manifold.distributions import (
            HypersphericalUniform,
            ProductDistribution,
            UniformBox,
        )

        half = torch.full((3,), self.box)
        return ProductDistribution([UniformBox(-half, half), HypersphericalUniform(4)])

    def _sample_prior(self, n: int, rng: np.random.Generator) -> np.ndarray:
        p = rng.uniform(-self.box, self.box, size=(n, 3))
        return np.concatenate([p, uniform_sphere(n, 4, rng)], axis=1)

    def _simulate(self, theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        p, q = theta[:, :3], theta[:, 3:]
        world = p[:, None, :] + np.einsum("nij,kj->nki", quaternion_to_matrix(q), self.markers)
        noisy = world + self.noise * rng.standard_normal(world.shape)
        return noisy.reshape(len(theta), -1)

    def log_likelihood(self, theta: Tensor, x: Tensor) -> Tensor:
        v = torch.as_tensor(self.markers, dtype=theta.dtype)
        p, q = theta[..., :3], theta[..., 3:]
        world = p.unsqueeze(-2) + torch.einsum("...ij,kj->...ki", quaternion_to_matrix(q), v)
        obs = x.to(theta.dtype).reshape(*x.shape[:-1], len(v), 3)
        sq = ((obs - world) ** 2).sum((-1, -2))
        k = len(v)
        return -0.5 * sq / self.noise**2 - 1.5 * k * math.log(2 * math.pi * self.noise**2)

    def _split_obs(self, x: np.ndarray | Tensor) -> np.ndarray:
        return np.asarray(torch.as_tensor(x, dtype=torch.float64)).reshape(-1, 3)

    def bingham_matrix(self, x: np.ndarray | Tensor) -> np.ndarray:
        """A (4, 4) of the (box-free) orientation marginal exp(q^T A q), one observation x."""
        m = self._split_obs(x)
        mc, vc = m - m.mean(0), self.markers - self.markers.mean(0)
        a = sum(rotation_form(mc[k], vc[k]) for k in range(len(vc)))
        return a / self.noise**2

    def _position_mean(self, x: np.ndarray | Tensor, q: np.ndarray) -> np.ndarray:
        m = self._split_obs(x)
        return m.mean(0) - quaternion_to_matrix(q) @ self.markers.mean(0)

    def _reference(self, x: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
        a = self.bingham_matrix(x)
        std = self.noise / math.sqrt(len(self.markers))
        out = np.empty((0, 7))
        for _ in range(10_000):
            if len(out) >= n:
                break
            m = max(2 * (n - len(out)), 256)
            q = bingham_sample(a, m, rng)
            p = self._position_mean(x, q) + std * rng.standard_normal((m, 3))
            inside = (np.abs(p) <= self.box).all(-1)
            out = np.concatenate([out, np.concatenate([p, q], axis=1)[inside]], axis=0)
        if len(out) < n:
            raise ValueError("x lies too far outside the prior box for rejection sampling")
        return out[:n]

    def posterior_mode(self, x: Tensor) -> Tensor:
        """The mode: the Bingham mode and its Gaussian mean when that lies inside the box.

        Otherwise, for fixed q the likelihood is an isotropic quadratic in p, so the best p in
        the box is the clipped mean; the orientation then maximises that profile (Nelder-Mead
        from the unconstrained mode).
        """
        evals, evecs = np.linalg.eigh(self.bingham_matrix(x))
        q = evecs[:, np.argmax(evals)]
        xt = torch.as_tensor(x, dtype=torch.float64)

        def position(q: np.ndarray) -> np.ndarray:
            return np.clip(self._position_mean(x, q / np.linalg.norm(q)), -self.box, self.box)

        if (np.abs(self._position_mean(x, q)) > self.box).any():

            def neg_profile(q: np.ndarray) -> float:
                q = q / np.linalg.norm(q)
                theta = torch.as_tensor(np.concatenate([position(q), q]))
                return -float(self.log_likelihood(theta, xt))

            opt = minimize(
                neg_profile,
                q,
                method="Nelder-Mead",
                options={"xatol": 1e-10, "fatol": 1e-12, "maxiter": 20_000},
            )
            q = opt.x / np.linalg.norm(opt.x)
        q = q if q[0] >= 0 else -q
        return torch.as_tensor(np.concatenate([position(q), q]), dtype=torch.float32)
