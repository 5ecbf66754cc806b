"""Support constraints and parameter checks shared by the manifold distributions.

``sphere`` is the constraint ``| ||x|| - 1 | <= atol`` on the last axis (``event_dim = 1``);
:class:`ProductConstraint` joins the supports of the factors of a product distribution, each
checked on its own slice of the last axis.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Sequence

import torch
from torch import Tensor
from torch.distributions import Distribution, Independent, constraints

from sbi_manifold.manifolds import DEFAULT_ATOL

__all__ = [
    "SphereConstraint",
    "sphere",
    "ProductConstraint",
    "resolve_validate",
    "is_sphere_constraint",
    "without_validation",
    "log_prob_on_support",
    "declared_support",
    "inside_support",
    "log_prob_inside",
]


class SphereConstraint(constraints.Constraint):
    """Unit vectors along the last axis: ``| ||x|| - 1 | <= atol``.

    Args:
        atol: tolerance on the norm.
    """

    event_dim = 1

    def __init__(self, atol: float = DEFAULT_ATOL) -> None:
        self.atol = atol
        super().__init__()

    def check(self, value: Tensor) -> Tensor:
        """Boolean tensor of shape value.shape[:-1]."""
        return (torch.linalg.vector_norm(value, dim=-1) - 1.0).abs() <= self.atol

    def __repr__(self) -> str:
        return f"SphereConstraint(atol={self.atol:g})"


#: The unit-sphere constraint with the default tolerance.
sphere = SphereConstraint()


def is_sphere_constraint(constraint: object) -> bool:
    """Whether ``constraint`` is a unit-sphere support: this module's :class:`SphereConstraint`
    or pyro's ``constraints.sphere`` (the support of ``pyro.distributions.ProjectedNormal``),
    recognised without importing pyro."""
    if isinstance(constraint, SphereConstraint):
        return True
    kind = type(constraint)
    return kind.__name__ == "_Sphere" and kind.__module__.startswith("pyro.")


class ProductConstraint(constraints.Constraint):
    """The product of constraints, each on a slice of the last axis.

    Args:
        factors: one constraint per factor.
        dims: the length of each factor's slice.
    """

    event_dim = 1

    def __init__(self, factors: Sequence[constraints.Constraint], dims: Sequence[int]) -> None:
        # pyro's sphere tolerates only a few float32 ulps; points that geodesic steps keep on
        # the sphere to 1e-6 must pass, so it is read as this module's sphere.
        self.factors = [sphere if is_sphere_constraint(c) else c for c in factors]
        self.dims = [int(d) for d in dims]
        super().__init__()

    @property
    def is_discrete(self) -> bool:  # type: ignore[override]
        return any(c.is_discrete for c in self.factors)

    def check(self, value: Tensor) -> Tensor:
        """Boolean tensor of shape value.shape[:-1]."""
        ok = torch.ones(value.shape[:-1], dtype=torch.bool, device=value.device)
        for c, part in zip(self.factors, torch.split(value, self.dims, dim=-1), strict=True):
            ok = ok & inside_support(c, part)
        return ok

    def __repr__(self) -> str:
        return f"ProductConstraint({', '.join(repr(c) for c in self.factors)})"


def resolve_validate(validate_args: bool | None) -> bool:
    """The flag for checking points: True unless ``validate_args is False``.

    Parameters are checked at construction and points in ``log_prob`` unless the user passes
    ``validate_args=False`` (then a point off the support has log density -inf, see
    :func:`log_prob_on_support`). Torch's global default is not followed: importing sbi imports
    zuko, which turns it off for every distribution, and a density evaluated off the manifold
    would then return a number instead of an error. The library's own inner loops (MAP, MCMC,
    sampling) evaluate densities through :func:`without_validation` copies after checking the
    points once.
    """
    return True if validate_args is None else bool(validate_args)


def without_validation(distribution: Distribution) -> Distribution:
    """A shallow copy of ``distribution`` whose ``log_prob`` does not check its points.

    For inner loops that check their points once (or keep them on the manifold by
    construction): the checks of torch's ``_validate_sample`` cost more than some densities.
    Factors of a :class:`~sbi_manifold.distributions.ProductDistribution` and the base of an
    ``Independent`` are copied the same way; the original is left as it was.
    """
    if not isinstance(distribution, Distribution):
        raise ValueError(f"distribution must be a Distribution, got {type(distribution).__name__}")
    new = copy.copy(distribution)
    new._validate_args = False
    new._trusted_points = True  # read by log_prob_on_support: no check at all
    if isinstance(getattr(distribution, "distributions", None), list):  # a product
        new.distributions = [without_validation(d) for d in distribution.distributions]
    if isinstance(distribution, Independent):
        new.base_dist = without_validation(distribution.base_dist)
    return new


def declared_support(distribution: Distribution) -> constraints.Constraint | None:
    """``distribution.support``, or None for a distribution that declares none."""
    try:
        return distribution.support
    except NotImplementedError:
        return None


def inside_support(support: constraints.Constraint, value: Tensor) -> Tensor:
    """Boolean tensor of shape ``value.shape[:-1]``: whether each point ``value[..., :]`` lies
    in ``support`` (constraints on single coordinates, ``event_dim = 0``, answer per coordinate
    and are reduced over the last axis)."""
    inside = support.check(value)
    while inside.dim() > value.dim() - 1:
        inside = inside.all(-1)
    return inside


def log_prob_inside(
    log_prob: Callable[[Tensor], Tensor], value: Tensor, inside: Tensor, anchor: Tensor
) -> Tensor:
    r"""``log_prob(value)`` where ``inside``, :math:`-\infty` elsewhere.

    The formula is evaluated at ``anchor`` (a point of the support, broadcast against
    ``value``) in place of the points outside, so that it never sees a point off the manifold
    and its gradients stay finite (zero there).

    Args:
        log_prob: the density's formula, valid on the support: ``(..., D) -> (...)``.
        value: points ``(..., D)``.
        inside: ``(...)`` bool, from :func:`inside_support`.
        anchor: a point of the support ``(D,)`` (or broadcastable to ``value``).
    """
    lp = log_prob(torch.where(inside[..., None], value, anchor.to(value)))
    return torch.where(inside, lp, torch.full_like(lp, -math.inf))


def log_prob_on_support(
    distribution: Distribution, value: Tensor, log_prob: Callable[[Tensor], Tensor]
) -> Tensor:
    r"""``log_prob(value)`` with the points checked as the distribution's flags say.

    - validating (the default): a point outside the support raises a ``ValueError``
      (torch's ``_validate_sample``);
    - not validating (``validate_args=False``, or sbi's ``process_prior``, which turns
      validation off on the prior it is given so that points outside the support can be
      evaluated): a point outside the support, or with a NaN, has log density :math:`-\infty`
      (the density is zero there), never the number the formula gives off the manifold. It is
      evaluated at a point of the support (a draw, made once on a fork of torch's random
      stream), so gradients stay finite (:func:`log_prob_inside`);
    - a copy from :func:`without_validation` (inner loops whose points are on the manifold by
      construction), or a distribution without a support (a product with a factor that
      declares none): nothing is checked.

    Args:
        distribution: its ``support`` gives the check.
        value: points ``(..., D)``.
        log_prob: the density's formula, valid on the support.
    """
    if distribution._validate_args:
        distribution._validate_sample(value)
        return log_prob(value)
    if getattr(distribution, "_trusted_points", False):
        return log_prob(value)
    support = declared_support(distribution)
    if support is None:
        return log_prob(value)
    inside = inside_support(support, value)
    if bool(inside.all()):
        return log_prob(value)
    anchor = getattr(distribution, "_support_anchor", None)
    if anchor is None:
        with torch.random.fork_rng(devices=[]), torch.no_grad():
            anchor = distribution.sample()
        distribution._support_anchor = anchor
    return log_prob_inside(log_prob, value, inside, anchor)
