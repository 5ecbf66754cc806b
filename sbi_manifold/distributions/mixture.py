r"""Mixtures of power-spherical distributions, optionally antipodal (for quaternions).

.. math::

    p(x) = \sum_{k=1}^K w_k\, p_k(x), \qquad
    p_k = \begin{cases}
        \mathrm{PS}(\nu_k, \kappa_k) & \text{antipodal = False} \\
        \tfrac12 \mathrm{PS}(\nu_k, \kappa_k) + \tfrac12 \mathrm{PS}(-\nu_k, \kappa_k)
            & \text{antipodal = True}
    \end{cases}

The antipodal form is the paper's orientation prior (20 modes, :math:`\kappa = 8`): since
:math:`q` and :math:`-q` are one rotation, :math:`p(q) = p(-q)` holds exactly, bit for bit, because
both halves of a component are computed from the same two squared distances
:math:`\|x \mp \nu_k\|^2`, which merely swap when :math:`x \to -x`. Everything is combined by
log-sum-exp; where one half vanishes (:math:`x = \mp\nu_k`) its log is :math:`-\infty` with a
zero gradient, so the gradient of ``log_prob`` is finite everywhere.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor
from torch.distributions import Categorical, Distribution, constraints

from sbi_manifold.distributions.constraints import resolve_validate, sphere
from sbi_manifold.distributions.power_spherical import (
    PowerSpherical,
    _as_tensor,
    _log_normalizer_half,
    _power,
    _t_moments,
    check_concentration,
    check_unit,
    log_half_one_plus_cos,
)
from sbi_manifold.manifolds import Quaternion, Sphere

__all__ = ["PowerSphericalMixture"]

#: Tolerance on | sum(weights) - 1 |.
WEIGHTS_ATOL = 1e-4


def _check_weights(weights: Tensor) -> None:
    if not torch.isfinite(weights).all():
        raise ValueError("weights must be finite, found non-finite entries")
    if (weights < 0).any():
        raise ValueError(f"weights must be >= 0, found minimum {float(weights.min()):.3g}")
    err = (weights.sum(-1) - 1.0).abs()
    if (err > WEIGHTS_ATOL).any():
        raise ValueError(
            "weights must sum to one along the last axis, found a sum off by "
            f"{float(err.max()):.3g}"
        )


class PowerSphericalMixture(Distribution):
    r"""Mixture of K power-spherical components on S^(d-1).

    Args:
        locs: component directions nu_k, unit vectors of shape (*batch, K, d), d >= 2.
        concentration: kappa >= 0: a number, or a tensor broadcastable to (*batch, K).
        weights: mixture weights broadcastable to (*batch, K), >= 0, summing to one along the
            last axis; uniform when None.
        antipodal: make every component the half-half mixture of PS(nu_k) and PS(-nu_k), so that
            ``log_prob(x) == log_prob(-x)`` (unit quaternions as rotations).
        validate_args: check parameters and points; when None, parameters are checked
            and points are checked too (``False`` turns both checks off; see
            ``constraints.resolve_validate``).

    ``event_shape == (d,)``; ``sample`` returns (*sample_shape, *batch, d) (sampling by
    component; not reparameterised).
    """

    arg_constraints = {
        "locs": constraints.independent(sphere, 1),
        "concentration": constraints.nonnegative,
        "weights": constraints.simplex,
    }
    support = sphere
    has_rsample = False

    def __init__(
        self,
        locs: Tensor,
        concentration: Tensor | float,
        weights: Tensor | None = None,
        antipodal: bool = False,
        validate_args: bool | None = None,
    ) -> None:
        if not isinstance(locs, Tensor):
            raise ValueError(f"locs must be a torch.Tensor, got {type(locs).__name__}")
        if locs.dim() < 2 or locs.shape[-1] < 2 or locs.shape[-2] < 1:
            raise ValueError(
                f"locs must have shape (..., K, d) with K >= 1 and d >= 2, got {tuple(locs.shape)}"
            )
        if not locs.is_floating_point():
            locs = locs.to(torch.get_default_dtype())
        k, d = locs.shape[-2:]
        concentration = _as_tensor(concentration, locs, "concentration")
        if weights is None:
            weights = torch.full((k,), 1.0 / k, dtype=locs.dtype, device=locs.device)
        weights = _as_tensor(weights, locs, "weights")
        for name, t in (("concentration", concentration), ("weights", weights)):
            try:
                torch.broadcast_shapes(t.shape, locs.shape[:-1])
            except RuntimeError as err:
                raise ValueError(
                    f"{name} of shape {tuple(t.shape)} does not broadcast with (*batch, K) = "
                    f"{tuple(locs.shape[:-1])} taken from locs {tuple(locs.shape)}"
                ) from err
        if weights.dim() == 0:
            raise ValueError("weights must have a last axis of length K, got a scalar")
        batch_shape = torch.broadcast_shapes(
            locs.shape[:-2], concentration.shape[:-1], weights.shape[:-1]
        )
        validate = resolve_validate(validate_args)
        if validate_args is not False:
            check_unit(locs, "locs")
            check_concentration(concentration)
            _check_weights(weights)
        self.dim = int(d)
        self.num_components = int(k)
        self.antipodal = bool(antipodal)
        self.locs = locs.expand(batch_shape + (k, d))
        self.concentration = concentration.expand(batch_shape + (k,))
        # Renormalise so that rounding in the user's weights does not bias the density.
        self.weights = (weights / weights.sum(-1, keepdim=True)).expand(batch_shape + (k,))
        super().__init__(batch_shape, torch.Size((self.dim,)), validate_args=False)
        self._validate_args = validate

    def expand(self, batch_shape, _instance=None) -> PowerSphericalMixture:
        new = self._get_checked_instance(PowerSphericalMixture, _instance)
        batch_shape = torch.Size(batch_shape)
        k, d = self.num_components, self.dim
        new.dim, new.num_components, new.antipodal = d, k, self.antipodal
        new.locs = self.locs.expand(batch_shape + (k, d))
        new.concentration = self.concentration.expand(batch_shape + (k,))
        new.weights = self.weights.expand(batch_shape + (k,))
        super(PowerSphericalMixture, new).__init__(batch_shape, self.event_shape, False)
        new._validate_args = self._validate_args
        return new

    @property
    def manifold(self) -> Sphere:
        """Quaternion() for antipodal mixtures on S^3, Sphere(d - 1) otherwise."""
        if self.antipodal and self.dim == 4:
            return Quaternion()
        return Sphere(self.dim - 1)

    @property
    def component_distribution(self) -> PowerSpherical:
        """The components PS(nu_k, kappa_k), batch shape (*batch, K)."""
        return PowerSpherical(self.locs, self.concentration, validate_args=False)

    def component_log_prob(self, value: Tensor) -> Tensor:
        """log p_k(x) for each component, shape (*sample_shape, *batch, K)."""
        x = value.unsqueeze(-2)
        log_plus, zero_plus, log_minus, zero_minus = log_half_one_plus_cos(x, self.locs)
        norm = _log_normalizer_half(self.concentration, self.dim)
        plus = norm + _power(self.concentration, log_plus, zero_plus)
        if not self.antipodal:
            return plus
        minus = norm + _power(self.concentration, log_minus, zero_minus)
        # A two-term sum is commutative in floating point: exact symmetry under x -> -x.
        return torch.logsumexp(torch.stack([plus, minus], dim=-1), dim=-1) - math.log(2.0)

    def _density_constants(self) -> tuple[Tensor, Tensor]:
        """(log C'_k + log w_k, ||nu_k||^2), shape (*batch, K) each, computed once per set of
        parameter values (the tensors' version counters key the cache)."""
        key = tuple((id(t), t._version) for t in (self.locs, self.concentration, self.weights))
        cached = getattr(self, "_constants_cache", None)
        if cached is None or cached[0] != key:
            norm = _log_normalizer_half(self.concentration, self.dim) + torch.log(self.weights)
            cached = (key, norm, (self.locs * self.locs).sum(-1))
            self._constants_cache = cached
        return cached[1], cached[2]

    def log_prob(self, value: Tensor) -> Tensor:
        """Log density at points ``value`` (..., d) broadcastable with the batch.

        When no parameter of the mixture requires a gradient (a prior), the value and its
        gradient in ``value`` come from :class:`_MixtureLogProb` in one pass (about 3x faster
        under autograd, which matters in the MAP's inner loop); otherwise autograd runs through
        :meth:`component_log_prob`.
        """
        if self._validate_args:
            self._validate_sample(value)
        if any(t.requires_grad for t in (self.locs, self.concentration, self.weights)):
            return torch.logsumexp(torch.log(self.weights) + self.component_log_prob(value), dim=-1)
        return _MixtureLogProb.apply(value, self)

    def sample(self, sample_shape: torch.Size | tuple = ()) -> Tensor:
        """Samples (*sample_shape, *batch, d): pick a component, then draw from it."""
        sample_shape = torch.Size(sample_shape)
        shape = sample_shape + self.batch_shape
        k, d = self.num_components, self.dim
        with torch.no_grad():
            idx = Categorical(probs=self.weights, validate_args=False).sample(sample_shape)
            locs = self.locs.expand(shape + (k, d))
            loc = locs.gather(-2, idx[..., None, None].expand(shape + (1, d))).squeeze(-2)
            kappa = self.concentration.expand(shape + (k,)).gather(-1, idx.unsqueeze(-1))
            x = PowerSpherical(loc, kappa.squeeze(-1), validate_args=False).sample()
            if self.antipodal:
                flip = torch.rand(shape, device=x.device) < 0.5
                x = torch.where(flip.unsqueeze(-1), -x, x)
        return x

    @property
    def mean(self) -> Tensor:
        """E[x], shape (*batch, d); zero for antipodal mixtures."""
        if self.antipodal:
            return self.locs.new_zeros(self.batch_shape + (self.dim,))
        mean_t, _ = _t_moments(self.concentration, self.dim)
        return ((self.weights * mean_t).unsqueeze(-1) * self.locs).sum(-2)

    @property
    def variance(self) -> Tensor:
        """Diagonal of the covariance, shape (*batch, d)."""
        _, second_t = _t_moments(self.concentration, self.dim)
        mu2 = self.locs * self.locs
        second = second_t.unsqueeze(-1) * mu2 + ((1.0 - second_t) / (self.dim - 1)).unsqueeze(
            -1
        ) * (1.0 - mu2)
        second = (self.weights.unsqueeze(-1) * second).sum(-2)
        return second - self.mean**2


def _gram_halves(value: Tensor, locs: Tensor, locs_sq: Tensor) -> tuple[Tensor, Tensor]:
    r"""(a, b) with :math:`a = \|x - \nu_k\|^2`, :math:`b = \|x + \nu_k\|^2` (..., K) from one
    matrix product :math:`t = x \nu^\top`: :math:`\|x\|^2 + \|\nu\|^2 \mp 2t`.

    Negating x negates t exactly (IEEE rounding is symmetric), so a and b swap bit for bit and
    the antipodal mixture stays exactly symmetric.
    """
    t = (value.unsqueeze(-2) @ locs.transpose(-1, -2)).squeeze(-2)
    sq = (value * value).sum(-1, keepdim=True) + locs_sq
    return (sq - 2.0 * t).clamp_min(0.0), (sq + 2.0 * t).clamp_min(0.0)


class _MixtureLogProb(torch.autograd.Function):
    r"""log p(x) of a :class:`PowerSphericalMixture` and its gradient in x, in one pass.

    With :math:`\ell^\pm_k = \log C'_k + \kappa_k \log((1 \pm t_k)/2)`, :math:`t_k = \nu_k^\top
    x`, and :math:`(1 + t_k)/2 = b_k / 4`, :math:`(1 - t_k)/2 = a_k / 4` on the sphere, the
    gradient is that of the :math:`\log(1 \pm t)` form,

    .. math:: \nabla_x \log p = \sum_k \Big(\rho^+_k \frac{2\kappa_k}{b_k}
              - \rho^-_k \frac{2 \kappa_k}{a_k}\Big) \nu_k,

    with :math:`\rho^\pm_k` the posterior responsibilities of the halves (only :math:`+` without
    ``antipodal``); a half with zero density contributes zero. Its tangential part is the
    Riemannian gradient of :meth:`PowerSphericalMixture.component_log_prob`'s form.
    """

    @staticmethod
    def forward(ctx, value: Tensor, mix: PowerSphericalMixture) -> Tensor:  # noqa: D102
        kappa = mix.concentration
        norm, locs_sq = mix._density_constants()
        a, b = _gram_halves(value, mix.locs, locs_sq)
        tiny = torch.finfo(value.dtype).tiny
        # log1p near the mode keeps full precision where the density peaks.
        log_plus = torch.where(
            a < b, torch.log1p(-a.clamp(max=2.0) / 4.0), torch.log(b.clamp_min(tiny) / 4.0)
        )
        plus = norm + torch.where((b <= tiny) & (kappa > 0), -math.inf, kappa * log_plus)
        if mix.antipodal:
            log_minus = torch.where(
                b < a, torch.log1p(-b.clamp(max=2.0) / 4.0), torch.log(a.clamp_min(tiny) / 4.0)
            )
            minus = norm + torch.where((a <= tiny) & (kappa > 0), -math.inf, kappa * log_minus)
            # A two-term log-sum-exp is commutative in floating point: exact symmetry.
            both = torch.logsumexp(torch.stack([plus, minus], -1), -1) - math.log(2.0)
            lp = torch.logsumexp(both, -1)
        else:
            lp = torch.logsumexp(plus, -1)
        if ctx.needs_input_grad[0]:
            rho_plus = torch.exp(plus - lp.unsqueeze(-1) - (math.log(2.0) if mix.antipodal else 0))
            coef = torch.where(rho_plus > 0, rho_plus * 2.0 * kappa / b.clamp_min(tiny), 0.0)
            if mix.antipodal:
                rho_minus = torch.exp(minus - lp.unsqueeze(-1) - math.log(2.0))
                coef = coef - torch.where(
                    rho_minus > 0, rho_minus * 2.0 * kappa / a.clamp_min(tiny), 0.0
                )
            grad = (coef.unsqueeze(-2) @ mix.locs).squeeze(-2)
            ctx.save_for_backward(grad)
            ctx.value_shape = value.shape
        return lp

    @staticmethod
    def backward(ctx, grad_output: Tensor) -> tuple[Tensor, None]:  # noqa: D102
        (grad,) = ctx.saved_tensors
        return (grad_output.unsqueeze(-1) * grad).sum_to_size(ctx.value_shape), None
