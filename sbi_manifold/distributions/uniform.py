r"""Uniform distributions: on the sphere, and on a box through the unit cube.

``HypersphericalUniform(dim)`` is uniform on :math:`S^{d-1} \subset \mathbb{R}^d` with density
:math:`1 / |S^{d-1}|`, :math:`|S^{d-1}| = 2 \pi^{d/2} / \Gamma(d/2)`.

``UniformBox(low, high)`` is the paper's position prior: :math:`u \sim U([-1, 1]^n)` mapped by the
affine bijection

.. math:: B(u) = \mathrm{low} + \tfrac{u + 1}{2} (\mathrm{high} - \mathrm{low}),
          \qquad B^{-1}(x) = 2 \tfrac{x - \mathrm{low}}{\mathrm{high} - \mathrm{low}} - 1,

so :math:`\log p(x) = -\sum_i \log(\mathrm{high}_i - \mathrm{low}_i)` inside the box. ``to_unit``
and ``from_unit`` expose :math:`B^{-1}` and :math:`B`, e.g. to feed networks rescaled
coordinates.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor
from torch.distributions import Distribution, constraints

from sbi_manifold.distributions.constraints import log_prob_on_support, resolve_validate, sphere
from sbi_manifold.distributions.fused import fused_log_prob
from sbi_manifold.manifolds import Euclidean, Sphere
from sbi_manifold.utils.shapes import broadcast_shapes

__all__ = ["HypersphericalUniform", "UniformBox"]


def _zero_like_sum(value: Tensor) -> Tensor:
    """A zero of shape value.shape[:-1] that is connected to value in the autograd graph."""
    s = value.sum(-1)
    return torch.where(torch.isfinite(s), s * 0.0, 0.0)


class HypersphericalUniform(Distribution):
    """Uniform distribution on the unit sphere of R^dim.

    Args:
        dim: ambient dimension d >= 2 (3 for S^2, 4 for unit quaternions).
        batch_shape: batch shape of the distribution.
        dtype, device: of samples and densities.
        validate_args: check points in ``log_prob`` (unless False).
    """

    arg_constraints: dict = {}
    support = sphere
    has_rsample = True

    def __init__(
        self,
        dim: int,
        batch_shape: torch.Size | tuple = (),
        dtype: torch.dtype | None = None,
        device: torch.device | str | None = None,
        validate_args: bool | None = None,
    ) -> None:
        if isinstance(dim, bool) or not isinstance(dim, int) or dim < 2:
            raise ValueError(f"dim must be an int >= 2 (the ambient dimension), got {dim!r}")
        self.dim = dim
        self.dtype = dtype or torch.get_default_dtype()
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        super().__init__(torch.Size(batch_shape), torch.Size((dim,)), validate_args=False)
        self._validate_args = resolve_validate(validate_args)

    def expand(self, batch_shape, _instance=None) -> HypersphericalUniform:
        new = self._get_checked_instance(HypersphericalUniform, _instance)
        new.dim, new.dtype, new.device = self.dim, self.dtype, self.device
        super(HypersphericalUniform, new).__init__(
            torch.Size(batch_shape), self.event_shape, validate_args=False
        )
        new._validate_args = self._validate_args
        return new

    def __repr__(self) -> str:
        return f"HypersphericalUniform(dim={self.dim}, batch_shape={tuple(self.batch_shape)})"

    @property
    def manifold(self) -> Sphere:
        """The sphere S^(dim-1)."""
        return Sphere(self.dim - 1)

    def log_surface_area(self) -> float:
        """log |S^(d-1)| = log 2 + (d/2) log pi - lgamma(d/2)."""
        return math.log(2.0) + 0.5 * self.dim * math.log(math.pi) - math.lgamma(0.5 * self.dim)

    def rsample(self, sample_shape: torch.Size | tuple = ()) -> Tensor:
        """Samples (*sample_shape, *batch, dim): normalised standard Gaussians."""
        shape = torch.Size(sample_shape) + self.batch_shape + self.event_shape
        g = torch.randn(shape, dtype=self.dtype, device=self.device)
        return g / torch.linalg.vector_norm(g, dim=-1, keepdim=True)

    def log_prob(self, value: Tensor) -> Tensor:
        """-log |S^(d-1)| at every point, shape broadcast of value.shape[:-1] and batch; off the
        sphere an error, or -inf with ``validate_args=False`` (:func:`log_prob_on_support`)."""
        return log_prob_on_support(self, value, lambda v: fused_log_prob(v, self._value_and_grad))

    def _fusable(self) -> bool:
        return True

    def _value_and_grad(self, value: Tensor, need_grad: bool) -> tuple[Tensor, None]:
        """The constant log density and a zero gradient (see ``fused_log_prob``)."""
        shape = broadcast_shapes(value.shape[:-1], self.batch_shape)
        return value.new_full(shape, -self.log_surface_area()), None

    def entropy(self) -> Tensor:
        return torch.full(
            self.batch_shape, self.log_surface_area(), dtype=self.dtype, device=self.device
        )

    @property
    def mean(self) -> Tensor:
        return torch.zeros(
            self.batch_shape + self.event_shape, dtype=self.dtype, device=self.device
        )

    @property
    def variance(self) -> Tensor:
        return torch.full(
            self.batch_shape + self.event_shape,
            1.0 / self.dim,
            dtype=self.dtype,
            device=self.device,
        )


class UniformBox(Distribution):
    """Uniform distribution on the box [low, high], written through the unit cube [-1, 1]^n.

    Args:
        low, high: corners of shape (*batch, n) (broadcastable), with high > low.
        validate_args: check parameters and points; when None, parameters are checked
            and points are checked too (``False`` turns both checks off; see
            ``constraints.resolve_validate``).
    """

    arg_constraints = {"low": constraints.real, "high": constraints.real}
    has_rsample = True

    def __init__(
        self, low: Tensor | list, high: Tensor | list, validate_args: bool | None = None
    ) -> None:
        low_t = torch.as_tensor(low)
        high_t = torch.as_tensor(high)
        dtype = torch.promote_types(low_t.dtype, high_t.dtype)
        if not dtype.is_floating_point:
            dtype = torch.get_default_dtype()
        low_t, high_t = low_t.to(dtype), high_t.to(dtype)
        for name, t in (("low", low_t), ("high", high_t)):
            if t.dim() < 1:
                raise ValueError(f"{name} must have shape (..., n), got a scalar")
        try:
            shape = broadcast_shapes(low_t.shape, high_t.shape)
        except RuntimeError as err:
            raise ValueError(
                f"low {tuple(low_t.shape)} and high {tuple(high_t.shape)} do not broadcast"
            ) from err
        if low_t.shape[-1] != high_t.shape[-1]:
            raise ValueError(
                f"low and high must have the same last dimension, got {tuple(low_t.shape)} and "
                f"{tuple(high_t.shape)}"
            )
        validate = resolve_validate(validate_args)
        if validate_args is not False:
            if not (torch.isfinite(low_t).all() and torch.isfinite(high_t).all()):
                raise ValueError("low and high must be finite")
            if (high_t <= low_t).any():
                gap = float((high_t - low_t).min())
                raise ValueError(
                    f"high must exceed low in every coordinate, found high - low = {gap:.3g}"
                )
        self.low = low_t.expand(shape)
        self.high = high_t.expand(shape)
        super().__init__(shape[:-1], shape[-1:], validate_args=False)
        self._validate_args = validate

    def expand(self, batch_shape, _instance=None) -> UniformBox:
        new = self._get_checked_instance(UniformBox, _instance)
        shape = torch.Size(batch_shape) + self.event_shape
        new.low, new.high = self.low.expand(shape), self.high.expand(shape)
        super(UniformBox, new).__init__(torch.Size(batch_shape), self.event_shape, False)
        new._validate_args = self._validate_args
        return new

    @constraints.dependent_property(is_discrete=False, event_dim=1)
    def support(self) -> constraints.Constraint:
        return constraints.independent(constraints.interval(self.low, self.high), 1)

    @property
    def manifold(self) -> Euclidean:
        """R^n."""
        return Euclidean(int(self.event_shape[0]))

    def to_unit(self, x: Tensor) -> Tensor:
        """B^-1: points (..., n) of the box to [-1, 1]^n."""
        return 2.0 * (x - self.low) / (self.high - self.low) - 1.0

    def from_unit(self, u: Tensor) -> Tensor:
        """B: points (..., n) of [-1, 1]^n to the box."""
        return self.low + 0.5 * (u + 1.0) * (self.high - self.low)

    def rsample(self, sample_shape: torch.Size | tuple = ()) -> Tensor:
        """Samples (*sample_shape, *batch, n) as B(u), u ~ U([-1, 1]^n)."""
        shape = torch.Size(sample_shape) + self.batch_shape + self.event_shape
        u = 2.0 * torch.rand(shape, dtype=self.low.dtype, device=self.low.device) - 1.0
        return self.from_unit(u)

    def log_prob(self, value: Tensor) -> Tensor:
        """-sum log(high - low) inside the box, -inf outside; shape value.shape[:-1] (broadcast)."""
        if self._validate_args:
            self._validate_sample(value)
        if self._fusable():
            return fused_log_prob(value, self._value_and_grad)
        inside = ((value >= self.low) & (value <= self.high)).all(-1)
        inner = _zero_like_sum(value) - torch.log(self.high - self.low).sum(-1)
        return torch.where(inside, inner, -math.inf)

    def _fusable(self) -> bool:
        return not (self.low.requires_grad or self.high.requires_grad)

    def _value_and_grad(self, value: Tensor, need_grad: bool) -> tuple[Tensor, None]:
        """-log volume inside the box, -inf outside, and a zero gradient (see
        ``fused_log_prob``); the log volume is computed once per set of bounds."""
        low, high = self.low, self.high
        key = (id(low), low._version, id(high), high._version, value.dtype)
        cached = getattr(self, "_volume_cache", None)
        if cached is None or cached[0] != key:
            neg_log_volume = -torch.log(high - low).sum(-1).to(value.dtype)
            cached = (key, neg_log_volume, torch.full_like(neg_log_volume, -math.inf))
            self._volume_cache = cached
        # clamp(x) == x exactly inside the closed box (and never for NaN).
        inside = (torch.clamp(value, low, high) == value).all(-1)
        return torch.where(inside, cached[1], cached[2]), None

    def entropy(self) -> Tensor:
        return torch.log(self.high - self.low).sum(-1)

    @property
    def mean(self) -> Tensor:
        return 0.5 * (self.low + self.high)

    @property
    def variance(self) -> Tensor:
        return (self.high - self.low) ** 2 / 12.0
