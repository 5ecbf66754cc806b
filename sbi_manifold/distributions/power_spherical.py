r"""The power-spherical distribution on :math:`S^{d-1}` (De Cao and Aziz, 2020, arXiv 2006.04437).

Density with respect to the surface measure, for a mean direction :math:`\mu` and a
concentration :math:`\kappa \ge 0`, with :math:`t = \mu^\top x`:

.. math::

    p(x; \mu, \kappa) = C(\kappa, d)\,(1 + t)^\kappa, \qquad
    C(\kappa, d)^{-1} = 2^{\alpha + \beta}\, \pi^\beta\,
        \frac{\Gamma(\alpha)}{\Gamma(\alpha + \beta)}, \qquad
    \alpha = \tfrac{d - 1}{2} + \kappa, \quad \beta = \tfrac{d - 1}{2}.

Under :math:`p`, :math:`(1 + t)/2 \sim \mathrm{Beta}(\alpha, \beta)` and the component of
:math:`x` orthogonal to :math:`\mu` is uniform on the sphere of radius :math:`\sqrt{1 - t^2}`.
Sampling draws :math:`z = (1 + t)/2` from the Beta law (as :math:`g_1 / (g_1 + g_2)` with
:math:`g_1 \sim \Gamma(\alpha)`, :math:`g_2 \sim \Gamma(\beta)`, reparameterised), builds
:math:`y = (t, \sqrt{1 - t^2}\, v)` with :math:`v` uniform on :math:`S^{d-2}`, and reflects
:math:`e_1` onto :math:`\mu` with a Householder reflection.

Numerics. The log normaliser is computed in float64 from log-gamma functions (finite for
:math:`\kappa` from 0 to beyond :math:`10^4`). The density is evaluated as
:math:`\log C' + \kappa \log((1 + t)/2)` with :math:`\log C' = \log C + \kappa \log 2`, and
:math:`(1 \pm t)/2 = \|x \pm \mu\|^2 / 4` (unit vectors): near :math:`\mu` through
``log1p(-||x - mu||^2 / 4)``, near :math:`-\mu` through ``log(||x + mu||^2 / 4)``, so both ends
keep full relative precision, the gradient is finite everywhere (zero where the density
vanishes), and the value at :math:`x = -\mu` is exactly :math:`-\infty` (for :math:`\kappa > 0`).
Both forms agree on the sphere, so the Riemannian gradient (the tangential part of the ambient
gradient) is the usual one; the ambient gradient may differ from that of the
:math:`\log(1 + \mu^\top x)` formula by a multiple of :math:`x`.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor
from torch.distributions import Distribution, Gamma, constraints

from sbi_manifold.distributions.constraints import log_prob_on_support, resolve_validate, sphere
from sbi_manifold.manifolds import DEFAULT_ATOL, Sphere
from sbi_manifold.utils.shapes import broadcast_shapes

__all__ = [
    "PowerSpherical",
    "power_spherical_log_normalizer",
    "log_half_one_plus_cos",
    "check_unit",
    "check_concentration",
]


def power_spherical_log_normalizer(concentration: Tensor, dim: int) -> Tensor:
    r"""log C(kappa, d) of the density C (1 + mu^T x)^kappa, computed in float64.

    Args:
        concentration: kappa, any shape, >= 0.
        dim: ambient dimension d (the sphere is S^(d-1)).

    Returns:
        Tensor of the shape and dtype of ``concentration``.
    """
    return _log_normalizer_half(concentration, dim) - (concentration.double() * math.log(2.0)).to(
        concentration.dtype
    )


def _log_normalizer_half(concentration: Tensor, dim: int) -> Tensor:
    """log C' = log C + kappa log 2, the normaliser of ((1 + t) / 2)^kappa."""
    kappa = concentration.double()
    beta = (dim - 1) / 2.0
    alpha = beta + kappa
    out = (
        torch.lgamma(alpha + beta)
        - torch.lgamma(alpha)
        - (dim - 1) * math.log(2.0)
        - beta * math.log(math.pi)
    )
    return out.to(concentration.dtype)


def _t_moments(concentration: Tensor, dim: int) -> tuple[Tensor, Tensor]:
    """E[t] and E[t^2] for t = mu^T x, from (1 + t) / 2 ~ Beta(alpha, beta)."""
    beta = (dim - 1) / 2.0
    alpha = beta + concentration
    s = alpha + beta
    mean = (alpha - beta) / s
    var = 4.0 * alpha * beta / (s * s * (s + 1.0))
    return mean, var + mean * mean


def _log_quarter(small: Tensor, large: Tensor) -> tuple[Tensor, Tensor]:
    """log(large / 4) for large = ||x + m||^2, small = ||x - m||^2 (their sum is 4 on S).

    Returns the value, finite with a finite gradient, and a mask of exact zeros of ``large``.
    """
    near_one = small < large
    # Both branches see harmless inputs so that neither back-propagates 0 * inf.
    s = torch.where(near_one, small, 0.0).clamp(max=2.0)
    big = torch.where(near_one, 1.0, large).clamp_min(torch.finfo(large.dtype).tiny)
    value = torch.where(near_one, torch.log1p(-s / 4.0), torch.log(big / 4.0))
    return value, large == 0


def log_half_one_plus_cos(x: Tensor, loc: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """log((1 + t) / 2) and log((1 - t) / 2), t = <x, loc>, accurate at both ends.

    Args:
        x: points (..., d); loc: directions (..., d), broadcastable.

    Returns:
        (log_plus, zero_plus, log_minus, zero_minus), each of the broadcast shape (...);
        ``zero_*`` marks the exact zeros (x = -loc, resp. x = loc) where the log is -inf;
        there the returned values are finite stand-ins with zero gradient. The computation is
        symmetric: swapping x for -x swaps the two halves bit for bit.
    """
    diff = x - loc
    summ = x + loc
    a = (diff * diff).sum(-1)
    b = (summ * summ).sum(-1)
    log_plus, zero_plus = _log_quarter(a, b)
    log_minus, zero_minus = _log_quarter(b, a)
    return log_plus, zero_plus, log_minus, zero_minus


def _power(concentration: Tensor, log_base: Tensor, zero: Tensor) -> Tensor:
    """kappa * log_base, with -inf where the base is exactly 0 and kappa > 0."""
    value = concentration * log_base
    return torch.where(zero & (concentration > 0), -math.inf, value)


def check_unit(t: Tensor, name: str, atol: float = DEFAULT_ATOL) -> None:
    """Raise ValueError naming ``name`` if t (..., d) holds non-unit or non-finite vectors."""
    if not torch.isfinite(t).all():
        raise ValueError(f"{name} must be finite, found non-finite entries")
    err = (torch.linalg.vector_norm(t, dim=-1) - 1.0).abs()
    if (err > atol).any():
        raise ValueError(
            f"{name} must hold unit vectors along the last axis: the largest | ||{name}|| - 1 | "
            f"is {float(err.max()):.3g} (tolerance {atol:g})"
        )


def check_concentration(c: Tensor, name: str = "concentration") -> None:
    """Raise ValueError naming ``name`` if c has negative or non-finite entries."""
    if not torch.isfinite(c).all():
        raise ValueError(f"{name} must be finite, found non-finite entries")
    if (c < 0).any():
        raise ValueError(f"{name} must be >= 0, found minimum {float(c.min()):.3g}")


def _as_tensor(value: Tensor | float, like: Tensor, name: str) -> Tensor:
    if isinstance(value, Tensor):
        return value.to(dtype=like.dtype, device=like.device)
    try:
        return torch.as_tensor(value, dtype=like.dtype, device=like.device)
    except (TypeError, ValueError, RuntimeError) as err:
        raise ValueError(f"{name} must be a number or a tensor, got {value!r}") from err


def _householder(y: Tensor, loc: Tensor) -> Tensor:
    """Reflect y (..., d) by the Householder map sending e_1 to loc (..., d)."""
    u = -loc.clone()
    u[..., 0] = u[..., 0] + 1.0
    uu = (u * u).sum(-1, keepdim=True)
    ok = uu > 1e-12  # loc == e_1: the identity
    coef = torch.where(ok, 2.0 * (u * y).sum(-1, keepdim=True) / torch.where(ok, uu, 1.0), 0.0)
    return y - coef * u


class PowerSpherical(Distribution):
    r"""Power-spherical distribution on S^(d-1).

    Args:
        loc: mean directions mu, unit vectors of shape (*batch, d), d >= 2.
        concentration: kappa >= 0, a number or a tensor broadcastable to ``batch``.
        validate_args: check parameters and points; when None, parameters are checked
            and points are checked too (``False`` turns both checks off; see
            ``constraints.resolve_validate``).

    ``event_shape == (d,)``; ``sample``/``rsample`` return (*sample_shape, *batch, d) and
    ``log_prob`` returns (*sample_shape, *batch).
    """

    arg_constraints = {"loc": sphere, "concentration": constraints.nonnegative}
    support = sphere
    has_rsample = True

    def __init__(
        self, loc: Tensor, concentration: Tensor | float, validate_args: bool | None = None
    ) -> None:
        if not isinstance(loc, Tensor):
            raise ValueError(f"loc must be a torch.Tensor, got {type(loc).__name__}")
        if loc.dim() < 1 or loc.shape[-1] < 2:
            raise ValueError(f"loc must have shape (..., d) with d >= 2, got {tuple(loc.shape)}")
        if not loc.is_floating_point():
            loc = loc.to(torch.get_default_dtype())
        concentration = _as_tensor(concentration, loc, "concentration")
        try:
            batch_shape = broadcast_shapes(loc.shape[:-1], concentration.shape)
        except RuntimeError as err:
            raise ValueError(
                f"concentration of shape {tuple(concentration.shape)} does not broadcast with "
                f"the batch shape {tuple(loc.shape[:-1])} of loc {tuple(loc.shape)}"
            ) from err
        validate = resolve_validate(validate_args)
        if validate_args is not False:
            check_unit(loc, "loc")
            check_concentration(concentration)
        self.dim = int(loc.shape[-1])
        self.loc = loc.expand(batch_shape + (self.dim,))
        self.concentration = concentration.expand(batch_shape)
        super().__init__(batch_shape, torch.Size((self.dim,)), validate_args=False)
        self._validate_args = validate

    def expand(self, batch_shape, _instance=None) -> PowerSpherical:
        new = self._get_checked_instance(PowerSpherical, _instance)
        batch_shape = torch.Size(batch_shape)
        new.dim = self.dim
        new.loc = self.loc.expand(batch_shape + (self.dim,))
        new.concentration = self.concentration.expand(batch_shape)
        super(PowerSpherical, new).__init__(batch_shape, self.event_shape, validate_args=False)
        new._validate_args = self._validate_args
        return new

    @property
    def manifold(self) -> Sphere:
        """The sphere S^(d-1) the distribution lives on."""
        return Sphere(self.dim - 1)

    def log_normalizer(self) -> Tensor:
        """log C(kappa, d) of the density C (1 + mu^T x)^kappa, shape batch."""
        return power_spherical_log_normalizer(self.concentration, self.dim)

    def log_prob(self, value: Tensor) -> Tensor:
        """Log density at points ``value`` (..., d) broadcastable with the batch; off the
        sphere an error, or -inf with ``validate_args=False`` (:func:`log_prob_on_support`)."""
        return log_prob_on_support(self, value, self._log_prob)

    def _log_prob(self, value: Tensor) -> Tensor:
        log_plus, zero_plus, _, _ = log_half_one_plus_cos(value, self.loc)
        return _log_normalizer_half(self.concentration, self.dim) + _power(
            self.concentration, log_plus, zero_plus
        )

    def rsample(self, sample_shape: torch.Size | tuple = ()) -> Tensor:
        """Reparameterised samples (*sample_shape, *batch, d)."""
        shape = torch.Size(sample_shape) + self.batch_shape
        beta = torch.full_like(self.concentration, (self.dim - 1) / 2.0)
        g1 = Gamma(beta + self.concentration, torch.ones_like(beta)).rsample(sample_shape)
        g2 = Gamma(beta, torch.ones_like(beta)).sample(sample_shape)
        total = g1 + g2
        # t = 2 z - 1 and sqrt(1 - t^2) = 2 sqrt(z (1 - z)) without cancellation.
        t = ((g1 - g2) / total).unsqueeze(-1)
        r = (2.0 * torch.sqrt(g1 * g2) / total).unsqueeze(-1)
        v = torch.randn(shape + (self.dim - 1,), dtype=self.loc.dtype, device=self.loc.device)
        v = v / torch.linalg.vector_norm(v, dim=-1, keepdim=True)
        y = torch.cat([t, r * v], dim=-1)
        return _householder(y, self.loc.expand(shape + (self.dim,)))

    @property
    def mean(self) -> Tensor:
        """E[x] = E[t] mu with E[t] = kappa / (d - 1 + kappa); shape (*batch, d)."""
        mean_t, _ = _t_moments(self.concentration, self.dim)
        return mean_t.unsqueeze(-1) * self.loc

    @property
    def variance(self) -> Tensor:
        """Diagonal of the covariance, shape (*batch, d)."""
        mean_t, second_t = _t_moments(self.concentration, self.dim)
        mu2 = self.loc * self.loc
        second = second_t.unsqueeze(-1) * mu2 + ((1.0 - second_t) / (self.dim - 1)).unsqueeze(
            -1
        ) * (1.0 - mu2)
        return second - (mean_t.unsqueeze(-1) * self.loc) ** 2

    def entropy(self) -> Tensor:
        """H = -log C' - kappa (psi(alpha) - psi(alpha + beta)); shape batch."""
        kappa = self.concentration.double()
        beta = (self.dim - 1) / 2.0
        alpha = beta + kappa
        expect = torch.digamma(alpha) - torch.digamma(alpha + beta)
        h = -_log_normalizer_half(kappa, self.dim) - kappa * expect
        return h.to(self.concentration.dtype)
