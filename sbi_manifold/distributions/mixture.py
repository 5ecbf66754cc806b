r"""Mixtures of power-spherical distributions, optionally antipodal (for quaternions).

.. math::

    p(x) = \sum_{k=1}^K w_k\, p_k(x), \qquad
    p_k = \begin{cases}
        \mathrm{PS}(\nu_k, \kappa_k) & \text{antipodal = False} \\
        \tfrac12 \mathrm{PS}(\nu_k, \kappa_k) + \tfrac12 \mathrm{PS}(-\nu_k, \kappa_k)
            & \text{antipodal = True}
    \end{cases}

The antipodal form is the paper's orientation prior (20 modes, :math:`\kappa = 8`): since
:math:`q` and :math:`-q` are one rotation, :math:`p(q) = p(-q)` holds exactly, bit for bit: the
density is computed from :math:`|\nu_k^\top x|` alone (the two halves of a component are
:math:`\log\frac{1 \pm |t|}{2}` in some order), and negating x negates every
:math:`\nu_k^\top x` exactly. Everything is combined by log-sum-exp; where one half vanishes
(:math:`x = \mp\nu_k`) its log is :math:`-\infty` with a zero gradient, so the gradient of
``log_prob`` is finite everywhere.

Speed: for a prior (no parameter requiring a gradient) ``log_prob`` returns its gradient with
its value from one matrix product for all K components and one autograd node
(:mod:`~sbi_manifold.distributions.fused`), about 30 tensor operations whatever K. On ten
quaternions (the MAP's inner loop, one thread, loaded machine) value and gradient of the
20-mode antipodal mixture cost 0.12 ms, against 0.30 ms for the earlier one-pass form (about 45
operations on the squared distances) and 0.50 ms for the component-wise form under autograd;
the box x mixture product prior 0.18 ms against 0.45 ms.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor
from torch.distributions import Categorical, Distribution, constraints

from sbi_manifold.distributions.constraints import log_prob_on_support, resolve_validate, sphere
from sbi_manifold.distributions.fused import fused_log_prob
from sbi_manifold.distributions.mixture_power_form import (
    POWER_FORM_MAX_CONCENTRATION,
    antipodal_power_form,
)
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
from sbi_manifold.utils.shapes import broadcast_shapes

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
                broadcast_shapes(t.shape, locs.shape[:-1])
            except RuntimeError as err:
                raise ValueError(
                    f"{name} of shape {tuple(t.shape)} does not broadcast with (*batch, K) = "
                    f"{tuple(locs.shape[:-1])} taken from locs {tuple(locs.shape)}"
                ) from err
        if weights.dim() == 0:
            raise ValueError("weights must have a last axis of length K, got a scalar")
        batch_shape = broadcast_shapes(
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

    def _density_constants(self) -> tuple:
        r"""Constants of :meth:`_value_and_grad`, computed once per set of parameter values
        (the tensors' version counters key the cache): :math:`c_k = \log w_k + \log C'_k`
        (:math:`- \log 2` when antipodal) and :math:`\kappa_k`, shape (*batch, K) each,
        contiguous; the transposed locations (*batch, d, K); the mask ``kappa == 0`` (None when
        no concentration is zero); and 0-d tensors 1/2 and 1 (a Python number in a tensor
        operation costs a conversion per call)."""
        locs, kappa, weights = self.locs, self.concentration, self.weights
        key = (id(locs), locs._version, id(kappa), kappa._version, id(weights), weights._version)
        cached = getattr(self, "_constants_cache", None)
        if cached is None or cached[0] != key:
            c = _log_normalizer_half(self.concentration, self.dim) + torch.log(self.weights)
            if self.antipodal:
                c = c - math.log(2.0)
            zero = self.concentration == 0
            cached = (
                key,
                c.contiguous(),
                self.concentration.contiguous(),
                self.locs.transpose(-1, -2).contiguous(),
                zero if bool(zero.any()) else None,
                self.locs.new_tensor(0.5),
                self.locs.new_tensor(1.0),
            )
            self._constants_cache = cached
        return cached[1:]

    def _power_constants(self, dtype: torch.dtype) -> tuple | None:
        """Constants of :func:`antipodal_power_form` for an antipodal mixture without batch
        shape, or None where that form does not apply (a concentration below 1, or above
        :data:`POWER_FORM_MAX_CONCENTRATION` for ``dtype``)."""
        locs, kappa, weights = self.locs, self.concentration, self.weights
        key = (id(locs), locs._version, id(kappa), kappa._version, id(weights), weights._version)
        cached = getattr(self, "_power_cache", None)
        if cached is None or cached[0] != key or cached[1] != dtype:
            c, kappa, locs_t = self._density_constants()[:3]
            limit = POWER_FORM_MAX_CONCENTRATION.get(dtype, 0.0)
            applies = self.antipodal and locs.dim() == 2 and dtype == locs.dtype
            if not applies or not bool(((kappa >= 1) & (kappa <= limit)).all()):
                constants = None
            else:
                top = c.max()
                w = torch.exp(c - top)
                constants = (
                    locs_t,
                    kappa,
                    kappa - 1.0,
                    w,
                    (w * kappa * 0.5).unsqueeze(-1) * locs,
                    top,
                    locs.new_tensor(0.5),
                    locs.new_tensor(1.0),
                )
            cached = (key, dtype, constants)
            self._power_cache = cached
        return cached[2]

    def log_prob(self, value: Tensor) -> Tensor:
        """Log density at points ``value`` (..., d) broadcastable with the batch.

        When no parameter of the mixture requires a gradient (a prior), the value and its
        gradient in ``value`` come from :meth:`_value_and_grad` in one pass (one autograd node,
        :mod:`~sbi_manifold.distributions.fused`; it matters in the MAP's inner loop);
        otherwise autograd runs through :meth:`component_log_prob`. A point of another floating
        dtype than the mixture's is promoted (``torch.promote_types``), as torch's own
        distributions do: a float32 point under a float64 prior gives a float64 density. A
        point off the sphere is an error, or has log density -inf with ``validate_args=False``
        (:func:`~sbi_manifold.distributions.constraints.log_prob_on_support`).
        """
        return log_prob_on_support(self, value, self._log_prob)

    def _log_prob(self, value: Tensor) -> Tensor:
        value = value.to(torch.promote_types(value.dtype, self.locs.dtype))
        if not self._fusable():
            return torch.logsumexp(torch.log(self.weights) + self.component_log_prob(value), dim=-1)
        return fused_log_prob(value, self._value_and_grad)

    def _fusable(self) -> bool:
        return not (
            self.locs.requires_grad
            or self.concentration.requires_grad
            or self.weights.requires_grad
        )

    def _value_and_grad(self, value: Tensor, need_grad: bool) -> tuple[Tensor, Tensor | None]:
        r"""log p(x) and, with ``need_grad``, its gradient in x, in one pass.

        With :math:`t_k = \nu_k^\top x` and :math:`c_k = \log w_k + \log C'_k`, a plain
        mixture is :math:`\log p = \operatorname{LSE}_k (c_k + \kappa_k \log\frac{1 + t_k}{2})`.
        An antipodal one, with :math:`s_k = |t_k|` and :math:`c_k` lowered by :math:`\log 2`, is
        the log-sum-exp over the 2K halves :math:`\ell^\pm_k = c_k + \kappa_k \log\frac{1 \pm
        s_k}{2}`: the halves of a component are :math:`\log\frac{1 + t}{2}` and
        :math:`\log\frac{1 - t}{2}` in some order, so the density depends on x only through
        :math:`|t_k|` and :math:`p(x) = p(-x)` holds bit for bit (negating x negates every
        :math:`t_k` exactly). :math:`\log\frac{1 + s}{2}` is taken as ``log1p((s - 1) / 2)``
        (full precision at the mode), :math:`\log\frac{1 - s}{2}` as ``log((1 - s) / 2)``
        (an exact subtraction near :math:`s = 1`, :math:`-\infty` at it).

        The gradient is that of the :math:`\log(1 \pm t)` form, from one more matrix product,

        .. math:: \nabla_x \log p = \sum_k \operatorname{sign}(t_k)\Big(\rho^+_k
                  \frac{\kappa_k}{1 + s_k} - \rho^-_k \frac{\kappa_k}{1 - s_k}\Big) \nu_k,

        with :math:`\rho^\pm_k` the responsibilities of the halves (for a plain mixture
        :math:`s = t`, :math:`\operatorname{sign} = 1` and no :math:`\rho^-`); a half with zero
        density contributes zero. Its tangential part is the Riemannian gradient of the density
        of :meth:`component_log_prob`. About 30 tensor operations whatever K.

        Args:
            value: points (..., d), broadcastable with the batch.
            need_grad: also return the gradient.

        Returns:
            log p of the broadcast shape (...,), and the gradient (..., d) or None.
        """
        if value.dtype != self.locs.dtype:  # the constants are in locs' dtype: promote both
            dtype = torch.promote_types(value.dtype, self.locs.dtype)
            params = (self.locs.to(dtype), self.concentration.to(dtype), self.weights.to(dtype))
            other = PowerSphericalMixture(*params, self.antipodal, validate_args=False)
            return other._value_and_grad(value.to(dtype), need_grad)
        power = self._power_constants(value.dtype)
        if power is not None:
            return antipodal_power_form(value, power, need_grad)
        c, kappa, locs_t, zero, half_t, one = self._density_constants()
        if locs_t.dim() == 2:
            t = value @ locs_t
        else:
            t = (value.unsqueeze(-2) @ locs_t).squeeze(-2)
        s = t.abs().clamp_max_(1.0) if self.antipodal else t.clamp(-1.0, 1.0)
        half = s * half_t
        plus = torch.addcmul(c, kappa, torch.log1p(half - half_t))  # log((1 + s) / 2)
        if zero is not None:  # kappa = 0: a constant half (not 0 * -inf)
            plus = torch.where(zero, c, plus)
        if self.antipodal:
            minus = torch.addcmul(c, kappa, torch.log(half_t - half))  # log((1 - s) / 2)
            if zero is not None:
                minus = torch.where(zero, c, minus)
            terms = torch.cat([plus, minus], -1)
            top = terms.amax(-1, keepdim=True)  # finite: the + halves are
        else:
            terms = plus
            top = torch.nan_to_num(terms.amax(-1, keepdim=True), neginf=0.0)
        e = torch.exp(terms - top)
        total = e.sum(-1, keepdim=True)
        lp = torch.log(total).add_(top).squeeze(-1)
        if not need_grad:
            return lp, None
        rho = e / total
        if self.antipodal:
            k = self.num_components
            # Where 1 - s < eps only a half with kappa < 1 has a weight (its gradient is singular
            # there): the floor keeps the gradient finite. With kappa >= 1, rho = O((1 - s)).
            eps = torch.finfo(value.dtype).eps
            coef = rho[..., :k] / (s + one) - rho[..., k:] / (one - s).clamp_min_(eps)
            coef = coef.mul_(kappa).mul_(torch.sign(t))
        else:
            # NaN only where p = 0 (every component vanishes): a zero gradient there.
            coef = torch.nan_to_num(rho * kappa / (s + one), nan=0.0, posinf=0.0)
        if locs_t.dim() == 2:
            grad = coef @ self.locs
        else:
            grad = (coef.unsqueeze(-2) @ self.locs).squeeze(-2)
        return lp, grad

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
