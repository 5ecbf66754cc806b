r"""Task (b): a rotation in SO(3) observed through noisy rotated reference vectors.

A unit quaternion :math:`q` (uniform on :math:`S^3`, i.e. a uniform rotation) rotates fixed
reference vectors :math:`v_1, \dots, v_K`; each is observed with isotropic Gaussian noise,

.. math::

    x_k = R(q) v_k + \sigma \varepsilon_k, \qquad \varepsilon_k \sim \mathcal{N}(0, I_3).

Since :math:`\|R(q) v_k\| = \|v_k\|`, the log-likelihood is, up to a constant,
:math:`\sigma^{-2} \sum_k x_k^\top R(q) v_k = q^\top A q` with
:math:`A = \sigma^{-2} \sum_k K(x_k, v_k)` (see :func:`~simulators.toy.geometry.rotation_form`):
the posterior is a Bingham distribution on :math:`S^3`, invariant under :math:`q \to -q`. Its
mode is the leading eigenvector of :math:`A` and it is sampled exactly by rejection
(:func:`~simulators.toy.geometry.bingham_sample`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor
from torch.distributions import Distribution

from sbi_manifold.manifolds import Quaternion
from sbi_manifold.rotations import quaternion_to_matrix
from simulators.toy.base import ToyTask
from simulators.toy.geometry import (
    bingham_sample,
    rotation_form,
    uniform_sphere,
)

__all__ = ["RotationTask"]


class RotationTask(ToyTask):
    """A uniform rotation observed through K noisy rotated reference vectors.

    Args:
        noise: the noise standard deviation sigma > 0.
        references: the reference vectors, shape (K, 3); at least two non-parallel vectors
            make the rotation identifiable.

    Observations are flat, x_shape = (3 K,): (x_1, ..., x_K).
    """

    name = "rotation"

    def __init__(
        self,
        noise: float = 0.4,
        references: Sequence[Sequence[float]] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
    ) -> None:
        if not noise > 0:
            raise ValueError(f"noise must be > 0, got {noise}")
        v = np.asarray(references, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 1:
            raise ValueError(f"references must have shape (K, 3), got {v.shape}")
        self.manifold = Quaternion()
        self.noise = float(noise)
        self.references = v
        self.x_shape = (3 * len(v),)
        self._forms = [rotation_form(np.eye(3)[i], v[k]) for k in range(len(v)) for i in range(3)]

    @property
    def prior(self) -> Distribution:
        from sbi_manifold.distributions import HypersphericalUniform

        return HypersphericalUniform(4)

    def _sample_prior(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return uniform_sphere(n, 4, rng)

    def _simulate(self, theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        rotated = np.einsum("nij,kj->nki", quaternion_to_matrix(theta), self.references)
        noisy = rotated + self.noise * rng.standard_normal(rotated.shape)
        return noisy.reshape(len(theta), -1)

    def log_likelihood(self, theta: Tensor, x: Tensor) -> Tensor:
        v = torch.as_tensor(self.references, dtype=theta.dtype)
        rotated = torch.einsum("...ij,kj->...ki", quaternion_to_matrix(theta), v)
        obs = x.to(theta.dtype).reshape(*x.shape[:-1], len(v), 3)
        sq = ((obs - rotated) ** 2).sum((-1, -2))
        k = len(v)
        return -0.5 * sq / self.noise**2 - 1.5 * k * math.log(2 * math.pi * self.noise**2)

    def bingham_matrix(self, x: np.ndarray | Tensor) -> np.ndarray:
        """A (4, 4) with log p(q | x) = q^T A q + const, for one observation x (3 K,)."""
        obs = np.asarray(torch.as_tensor(x, dtype=torch.float64)).reshape(-1, 3)
        a = np.zeros((4, 4))
        for k in range(len(self.references)):
            a += rotation_form(obs[k], self.references[k])
        return a / self.noise**2

    def _reference(self, x: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
        return bingham_sample(self.bingham_matrix(x), n, rng)

    def posterior_mode(self, x: Tensor) -> Tensor:
        evals, evecs = np.linalg.eigh(self.bingham_matrix(x))
        q = evecs[:, np.argmax(evals)]
        return torch.as_tensor(q if q[0] >= 0 else -q, dtype=torch.float32)
