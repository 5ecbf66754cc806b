r"""Geometry and exact samplers behind the toy tasks (numpy float64, torch where differentiable).

- The rotation matrix :math:`R(q)` of a unit quaternion (:func:`sbi_manifold.rotations.
  quaternion_to_matrix`, written homogeneously) has entries that are quadratic forms in
  :math:`q`, and :math:`a^\top R(q) b = q^\top
  K(a, b) q` for a symmetric :math:`4 \times 4` matrix :math:`K(a, b)` (:func:`rotation_form`).
- Power-spherical law on :math:`S^{d-1}` (De Cao & Aziz 2020): density
  :math:`C(\kappa)(1 + \mu^\top x)^\kappa` with respect to the surface measure,
  :math:`\log C = -[(\alpha+\beta)\log 2 + \beta\log\pi + \log\Gamma(\alpha) -
  \log\Gamma(\alpha+\beta)]`, :math:`\alpha = (d-1)/2 + \kappa`, :math:`\beta = (d-1)/2`;
  sampled exactly as :math:`t = 2B - 1`, :math:`B \sim \mathrm{Beta}(\alpha, \beta)`, a uniform
  direction orthogonal to :math:`e_1`, and a Householder reflection taking :math:`e_1` to
  :math:`\mu`.
- Bingham law on :math:`S^{d-1}`: density :math:`\propto \exp(x^\top A x)`, sampled exactly by
  rejection from an angular central Gaussian envelope (Kent, Ganeiber & Mardia 2013, "A new
  method to simulate the Bingham and related distributions").
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import gammaln

from sbi_manifold.rotations import quaternion_to_matrix

__all__ = [
    "rotation_form",
    "uniform_sphere",
    "power_spherical_sample",
    "power_spherical_log_normalizer",
    "bingham_sample",
]


def _homogeneous_form(a: np.ndarray, b: np.ndarray, q: np.ndarray) -> float:
    return float(a @ quaternion_to_matrix(q) @ b)


def rotation_form(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The symmetric K (4, 4) with a^T R(q) b = q^T K q for every unit quaternion q.

    Args:
        a, b: vectors of shape (3,).

    Built by polarisation of the homogeneous quadratic map q -> a^T R(q) b.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    eye = np.eye(4)
    k = np.zeros((4, 4))
    diag = [_homogeneous_form(a, b, eye[i]) for i in range(4)]
    for i in range(4):
        k[i, i] = diag[i]
        for j in range(i + 1, 4):
            both = _homogeneous_form(a, b, eye[i] + eye[j])
            k[i, j] = k[j, i] = 0.5 * (both - diag[i] - diag[j])
    return k


def uniform_sphere(n: int, dim: int, rng: np.random.Generator) -> np.ndarray:
    """n points (n, dim) drawn uniformly on the unit sphere of R^dim."""
    g = rng.standard_normal((n, dim))
    return g / np.linalg.norm(g, axis=-1, keepdims=True)


def power_spherical_log_normalizer(dim: int, kappa: float) -> float:
    """log C(kappa) of the power-spherical density on the unit sphere of R^dim."""
    alpha = (dim - 1) / 2 + kappa
    beta = (dim - 1) / 2
    return -float(
        (alpha + beta) * math.log(2)
        + beta * math.log(math.pi)
        + gammaln(alpha)
        - gammaln(alpha + beta)
    )


def power_spherical_sample(mu: np.ndarray, kappa: float, rng: np.random.Generator) -> np.ndarray:
    """One power-spherical draw per row of mu.

    Args:
        mu: unit mean directions of shape (n, dim).
        kappa: concentration >= 0.
        rng: numpy generator.

    Returns:
        Unit vectors of shape (n, dim).
    """
    mu = np.atleast_2d(np.asarray(mu, dtype=np.float64))
    n, dim = mu.shape
    alpha = (dim - 1) / 2 + kappa
    beta = (dim - 1) / 2
    t = 2.0 * rng.beta(alpha, beta, size=n) - 1.0
    v = uniform_sphere(n, dim - 1, rng)
    y = np.concatenate([t[:, None], np.sqrt(np.clip(1 - t * t, 0, None))[:, None] * v], axis=1)
    # Householder reflection H = I - 2 u u^T / |u|^2 with u = e1 - mu maps e1 to mu.
    u = -mu.copy()
    u[:, 0] += 1.0
    un2 = (u * u).sum(-1, keepdims=True)
    safe = un2[:, 0] > 1e-20
    out = y.copy()
    out[safe] = y[safe] - 2.0 * u[safe] * (y[safe] * u[safe]).sum(-1, keepdims=True) / un2[safe]
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def _acg_b(lam: np.ndarray) -> float:
    """Root b in (0, d] of sum_i 1 / (b + 2 lam_i) = 1 (lam >= 0, min lam = 0)."""
    lo, hi = 1e-12, float(len(lam))
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if np.sum(1.0 / (mid + 2.0 * lam)) > 1.0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def bingham_sample(a: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    r"""Exact draws from the Bingham law with density :math:`\propto \exp(x^\top A x)`.

    Args:
        a: symmetric matrix of shape (d, d).
        n: number of draws.
        rng: numpy generator.

    Returns:
        Unit vectors of shape (n, d) (the sign of each draw is uniformly random).
    """
    a = np.asarray(a, dtype=np.float64)
    a = 0.5 * (a + a.T)
    evals, evecs = np.linalg.eigh(a)
    lam = evals.max() - evals  # f*(z) = exp(-z^T diag(lam) z) in the eigenbasis, lam >= 0
    d = len(lam)
    b = _acg_b(lam)
    omega = 1.0 + 2.0 * lam / b
    log_m = -(d - b) / 2 + (d / 2) * math.log(d / b)
    out = np.empty((0, d))
    while len(out) < n:
        m = max(2 * (n - len(out)), 64)
        y = rng.standard_normal((m, d)) / np.sqrt(omega)
        z = y / np.linalg.norm(y, axis=-1, keepdims=True)
        log_ratio = -(z * z * lam).sum(-1) + (d / 2) * np.log((z * z * omega).sum(-1)) - log_m
        accept = np.log(rng.uniform(size=m)) < log_ratio
        out = np.concatenate([out, z[accept]], axis=0)
    return out[:n] @ evecs.T
