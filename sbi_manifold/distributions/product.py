r"""Independent joints of distributions with 1-D events, concatenated along the last axis.

For factors :math:`p_1, \dots, p_m` on manifolds :math:`M_1, \dots, M_m` with ambient sizes
:math:`D_1, \dots, D_m`, the product lives on :math:`M_1 \times \dots \times M_m` with points
:math:`x = (x_1, \dots, x_m)` of size :math:`D = \sum_i D_i`, and

.. math:: \log p(x) = \sum_i \log p_i(x_i).

Any ``torch.distributions.Distribution`` whose event shape is 1-D is accepted (sbi's
``BoxUniform`` included). The manifold of a factor is its ``manifold`` attribute when it has
one, a sphere when its support is :data:`~sbi_manifold.distributions.constraints.sphere` or
pyro's ``constraints.sphere`` (so ``pyro.distributions.ProjectedNormal`` is a factor on
:math:`S^{d-1}`), and Euclidean space otherwise.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor
from torch.distributions import Distribution, constraints

from sbi_manifold.distributions.constraints import (
    ProductConstraint,
    declared_support,
    is_sphere_constraint,
    log_prob_on_support,
    resolve_validate,
    without_validation,
)
from sbi_manifold.distributions.fused import fusable, fused_log_prob
from sbi_manifold.manifolds import Euclidean, Manifold, Product, Sphere
from sbi_manifold.utils.shapes import broadcast_shapes

__all__ = ["ProductDistribution", "manifold_of"]


def _support_of(distribution: Distribution) -> constraints.Constraint:
    """A factor's support; one that declares none counts as its whole space."""
    support = declared_support(distribution)
    return constraints.independent(constraints.real, 1) if support is None else support


def manifold_of(distribution: Distribution) -> Manifold:
    """The manifold a distribution with a 1-D event lives on (see the module docstring)."""
    manifold = getattr(distribution, "manifold", None)
    if isinstance(manifold, Manifold):
        return manifold
    n = int(distribution.event_shape[0])
    support = declared_support(distribution)
    if is_sphere_constraint(support) and n >= 2:
        return Sphere(n - 1)
    return Euclidean(n)


class ProductDistribution(Distribution):
    """Independent joint of distributions with 1-D event shapes.

    Args:
        distributions: the factors, each with ``event_shape == (D_i,)`` and batch shapes that
            broadcast together.
        manifold: overrides the inferred ``Product`` of the factors' manifolds; its ``dims``
            must equal the factors' sizes.
        validate_args: check points in ``log_prob`` (unless False).

    ``event_shape == (sum D_i,)``; ``sample`` returns (*sample_shape, *batch, D).
    """

    arg_constraints: dict = {}

    def __init__(
        self,
        distributions: Sequence[Distribution],
        manifold: Product | None = None,
        validate_args: bool | None = None,
    ) -> None:
        if isinstance(distributions, Distribution) or not isinstance(distributions, (list, tuple)):
            raise ValueError("distributions must be a list or tuple of torch Distributions")
        if len(distributions) == 0:
            raise ValueError("distributions must hold at least one distribution")
        for i, d in enumerate(distributions):
            if not isinstance(d, Distribution):
                raise ValueError(
                    f"distributions[{i}] must be a torch Distribution, got {type(d).__name__}"
                )
            if len(d.event_shape) != 1:
                raise ValueError(
                    f"distributions[{i}] must have a 1-D event shape, got "
                    f"event_shape={tuple(d.event_shape)} (wrap scalars with Independent or "
                    f"give them batch_shape (1,) as sbi's BoxUniform does)"
                )
        try:
            batch_shape = broadcast_shapes(*(d.batch_shape for d in distributions))
        except RuntimeError as err:
            shapes = [tuple(d.batch_shape) for d in distributions]
            raise ValueError(
                f"distributions have batch shapes {shapes} that do not broadcast"
            ) from err
        self.distributions = list(distributions)
        self.dims = [int(d.event_shape[0]) for d in distributions]
        if manifold is None:
            manifold = Product(*(manifold_of(d) for d in distributions))
        elif not isinstance(manifold, Manifold) or list(manifold.dims) != self.dims:
            raise ValueError(f"manifold must be a Product with dims {self.dims}, got {manifold!r}")
        self._manifold = manifold
        super().__init__(batch_shape, torch.Size((sum(self.dims),)), validate_args=False)
        self._validate_args = resolve_validate(validate_args)

    def expand(self, batch_shape, _instance=None) -> ProductDistribution:
        new = self._get_checked_instance(ProductDistribution, _instance)
        batch_shape = torch.Size(batch_shape)
        new.distributions = [d.expand(batch_shape) for d in self.distributions]
        new.dims, new._manifold = list(self.dims), self._manifold
        super(ProductDistribution, new).__init__(batch_shape, self.event_shape, False)
        new._validate_args = self._validate_args
        return new

    def __repr__(self) -> str:
        return f"ProductDistribution([{', '.join(repr(d) for d in self.distributions)}])"

    @property
    def manifold(self) -> Product:
        """The product manifold of the factors."""
        return self._manifold

    @property
    def has_rsample(self) -> bool:  # type: ignore[override]
        return all(d.has_rsample for d in self.distributions)

    @property
    def support(self) -> ProductConstraint:  # type: ignore[override]
        """The factors' supports joined; a factor that declares none counts as its whole
        space (its points are finite vectors), so the other factors are still checked."""
        return ProductConstraint([_support_of(d) for d in self.distributions], self.dims)

    def split(self, value: Tensor) -> list[Tensor]:
        """Split points (..., D) into the factors' parts (..., D_i)."""
        return list(torch.split(value, self.dims, dim=-1))

    def _join(self, parts: list[Tensor], sample_shape: torch.Size) -> Tensor:
        """Concatenate parts (*sample_shape, *batch_i, D_i), broadcasting each batch_i."""
        lead = sample_shape + self.batch_shape
        out = []
        for p in parts:
            own = p.shape[len(sample_shape) : -1]
            pad = (1,) * (len(self.batch_shape) - len(own))
            out.append(
                p.reshape(sample_shape + pad + own + p.shape[-1:]).expand(lead + p.shape[-1:])
            )
        return torch.cat(out, dim=-1)

    def sample(self, sample_shape: torch.Size | tuple = ()) -> Tensor:
        sample_shape = torch.Size(sample_shape)
        return self._join([d.sample(sample_shape) for d in self.distributions], sample_shape)

    def rsample(self, sample_shape: torch.Size | tuple = ()) -> Tensor:
        if not self.has_rsample:
            raise NotImplementedError("some factors of this ProductDistribution lack rsample")
        sample_shape = torch.Size(sample_shape)
        return self._join([d.rsample(sample_shape) for d in self.distributions], sample_shape)

    def log_prob(self, value: Tensor) -> Tensor:
        """Sum of the factors' log densities, shape value.shape[:-1] (broadcast with batch).

        When every factor computes its gradient with its value (:mod:`~sbi_manifold.
        distributions.fused`: the library's mixtures and uniforms, with no parameter requiring a
        gradient and no batch shape), the sum and its gradient come in one pass, one autograd
        node for the whole product. A point off the support (of any factor) is an error, or has
        log density -inf with validation off (:func:`~sbi_manifold.distributions.constraints.
        log_prob_on_support`).
        """
        return log_prob_on_support(self, value, self._log_prob)

    def _log_prob(self, value: Tensor) -> Tensor:
        if self._fusable():
            return fused_log_prob(value, self._value_and_grad)
        parts = self.split(value)
        # The product's support check covers every factor, with the sphere's tolerance of
        # this library (pyro's own is a few ulps): the factors do not check again.
        factors = self._unchecked_factors()
        total = factors[0].log_prob(parts[0])
        for d, p in zip(factors[1:], parts[1:], strict=True):
            total = total + d.log_prob(p)
        return total

    def _fusable(self) -> bool:
        for d in self.distributions:
            if d.batch_shape or not fusable(d):
                return False
        return True

    def _value_and_grad(self, value: Tensor, need_grad: bool) -> tuple[Tensor, Tensor | None]:
        """Sum of the factors' log densities and, with ``need_grad``, the gradient (..., D)
        (None where every factor's gradient is zero); see ``fused_log_prob``."""
        parts = value.split_with_sizes(self.dims, dim=-1)
        total, grads = None, []
        for d, p in zip(self.distributions, parts, strict=True):
            lp, g = d._value_and_grad(p, need_grad)
            total = lp if total is None else total + lp
            grads.append(g)
        if not need_grad:
            return total, None
        given = [i for i, g in enumerate(grads) if g is not None]
        if not given:
            return total, None
        if len(given) == 1:  # one factor with a gradient (a box times a mixture): pad it
            i = given[0]
            before = sum(self.dims[:i])
            after = sum(self.dims[i + 1 :])
            return total, torch.nn.functional.pad(grads[i], (before, after))
        full = [torch.zeros_like(p) if g is None else g for g, p in zip(grads, parts, strict=True)]
        return total, torch.cat(full, -1)

    def _unchecked_factors(self) -> list[Distribution]:
        cached = getattr(self, "_unchecked", None)
        if cached is None or len(cached) != len(self.distributions):
            cached = [without_validation(d) for d in self.distributions]
            self._unchecked = cached
        return cached

    def entropy(self) -> Tensor:
        return sum(d.entropy() for d in self.distributions)

    @property
    def mean(self) -> Tensor:
        return self._join([d.mean for d in self.distributions], torch.Size())

    @property
    def variance(self) -> Tensor:
        return self._join([d.variance for d in self.distributions], torch.Size())
