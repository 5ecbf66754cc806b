r"""Supports: read the box a prior's support spans, project points onto it, evaluate a log
density that is -inf outside the support instead of raising, and copies of distributions that
skip their point checks in inner loops.

A prior uniform on a box :math:`[l, u]` over a Euclidean factor (the position of a grasp, sbi's
``BoxUniform``) has a support with faces; MAP and MLE take *projected* steps onto it,

.. math:: \Pi_{[l, u]}(\theta)_j = \min(\max(\theta_j, l_j), u_j),

so that a maximiser on the boundary is reached (projected gradient ascent).
:func:`support_box` reads the box off a distribution (factor by factor for a
:class:`~sbi_manifold.distributions.ProductDistribution`); :func:`project_box` clamps.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor
from torch.distributions import Distribution, Independent, Uniform

from sbi_manifold.distributions.constraints import (
    declared_support,
    inside_support,
    log_prob_inside,
    without_validation,
)
from sbi_manifold.distributions.product import ProductDistribution
from sbi_manifold.distributions.uniform import UniformBox
from sbi_manifold.manifolds import Euclidean, Manifold

__all__ = [
    "Bounds",
    "support_box",
    "project_box",
    "euclidean_coordinates",
    "support_safe_log_prob",
    "check_prior_on_manifold",
    "without_validation",
]

Bounds = tuple[Tensor, Tensor]


def _box_of(distribution: Distribution) -> Bounds | None:
    """Closed bounds (float64, shape (*batch, D)) of a box distribution, or None."""
    if isinstance(distribution, UniformBox):
        return distribution.low.double(), distribution.high.double()
    if (
        isinstance(distribution, Independent)
        and isinstance(distribution.base_dist, Uniform)
        and len(distribution.event_shape) == 1
        and distribution.reinterpreted_batch_ndims == 1
    ):  # sbi's BoxUniform; torch's Uniform gives log(0) at high, so stop one float below it
        base = distribution.base_dist
        high = base.high.double()
        return base.low.double(), torch.nextafter(high, torch.full_like(high, -torch.inf))
    if isinstance(distribution, ProductDistribution):
        parts = [_box_of(d) for d in distribution.distributions]
        if all(part is None for part in parts):
            return None
        batch = tuple(distribution.batch_shape)
        device = next(part[0].device for part in parts if part is not None)
        lows, highs = [], []
        for d, part in zip(distribution.distributions, parts, strict=True):
            n = int(d.event_shape[0])
            if part is None:
                inf = torch.full((n,), torch.inf, dtype=torch.float64, device=device)
                part = (-inf, inf)
            lows.append(part[0].double().expand(*batch, n))
            highs.append(part[1].double().expand(*batch, n))
        return torch.cat(lows, -1), torch.cat(highs, -1)
    return None


def _round_inward(low: Tensor, high: Tensor, dtype: torch.dtype) -> Bounds:
    """low, high cast to dtype, each rounded towards the inside of [low, high]."""
    lo, hi = low.to(dtype), high.to(dtype)
    lo = torch.where(lo.double() < low, torch.nextafter(lo, torch.full_like(lo, torch.inf)), lo)
    hi = torch.where(hi.double() > high, torch.nextafter(hi, torch.full_like(hi, -torch.inf)), hi)
    return lo, hi


def euclidean_coordinates(manifold: Manifold) -> Tensor:
    """(D,) bool: True on the coordinates of Euclidean factors."""
    return torch.cat([torch.full((f.D,), isinstance(f, Euclidean)) for f in manifold.factors])


def support_box(
    distribution: Distribution, manifold: Manifold, dtype: torch.dtype = torch.float32
) -> Bounds | None:
    r"""The box :math:`[l, u]` a prior's support spans on the Euclidean factors of ``manifold``.

    Recognised boxes: :class:`~sbi_manifold.distributions.UniformBox`, sbi's ``BoxUniform``
    (``Independent(Uniform)``, whose support excludes ``high``: the bound is the largest float
    below it) and, factor by factor, :class:`~sbi_manifold.distributions.ProductDistribution`.
    Coordinates that are not on a Euclidean factor of ``manifold``, or whose factor is not a box,
    get :math:`l = -\infty, u = +\infty`. Bounds are cast to ``dtype`` and rounded inwards, so
    every point of the closed box ``[low, high]`` has a finite prior density.

    Args:
        distribution: the prior (for a conditional prior: its distribution for one context).
        manifold: the parameter manifold; ``manifold.D`` must equal the event size.
        dtype: dtype of the returned bounds (that of the iterates).

    Returns:
        ``(low, high)`` of shape (*batch_shape, D), or None when no coordinate is bounded.
    """
    if tuple(distribution.event_shape) != (manifold.D,):
        raise ValueError(
            f"distribution has event_shape {tuple(distribution.event_shape)} but the manifold "
            f"{manifold!r} has points of size {manifold.D}"
        )
    box = _box_of(distribution)
    if box is None:
        return None
    flat = euclidean_coordinates(manifold).to(box[0].device)
    low = torch.where(flat, box[0], -torch.inf)
    high = torch.where(flat, box[1], torch.inf)
    if not (torch.isfinite(low).any() or torch.isfinite(high).any()):
        return None
    return _round_inward(low, high, dtype)


def project_box(x: Tensor, bounds: Bounds | None) -> Tensor:
    """Clamp points x (N, D) component-wise into the box ``bounds = (low, high)`` (broadcast
    against x); x itself when ``bounds`` is None."""
    if bounds is None:
        return x
    return torch.maximum(torch.minimum(x, bounds[1]), bounds[0])


def support_safe_log_prob(dist: Distribution) -> Callable[[Tensor], Tensor]:
    """theta (*S, D) -> log p(theta) (*S,) (broadcast with the batch shape), -inf outside the
    support instead of an error.

    Rows outside ``dist.support`` are evaluated at a point inside it (one prior draw, made on a
    fork of torch's global stream, which is left as it was) and then set to -inf, so
    validating distributions never raise and gradients stay finite.
    """
    support = declared_support(dist)
    fast = without_validation(dist)
    if support is None:
        return lambda theta: fast.log_prob(theta)
    with torch.random.fork_rng(devices=[]), torch.no_grad():
        anchor = dist.sample()

    def log_prob(theta: Tensor) -> Tensor:
        return log_prob_inside(fast.log_prob, theta, inside_support(support, theta), anchor)

    return log_prob


def check_prior_on_manifold(prior: Distribution, manifold: Manifold, num: int = 16) -> None:
    """Raise ``ValueError`` unless ``prior`` has event shape ``(D,)`` and its draws lie on
    ``manifold`` (a few draws, on a forked random stream so the caller's is untouched).

    Catches, at construction rather than after training, a prior of the wrong size
    (``HypersphericalUniform(4)`` with ``Sphere(2)``) and a prior of the right size on another
    space (``UniformBox(3)`` with ``Sphere(2)``).
    """
    if not isinstance(prior, Distribution):
        raise ValueError(f"prior must be a Distribution, got {type(prior).__name__}.")
    if tuple(prior.event_shape) != (manifold.D,):
        raise ValueError(
            f"the prior has event_shape {tuple(prior.event_shape)} but {manifold!r} has points "
            f"of size {manifold.D}: prior and manifold do not match."
        )
    with torch.random.fork_rng(devices=[]), torch.no_grad():
        draws = prior.sample((num,)).reshape(-1, manifold.D)
    try:
        manifold.check(draws, "prior draws")
    except ValueError as err:
        raise ValueError(
            f"the prior does not live on {manifold!r}: {err}. Pass the manifold the prior's "
            "samples lie on (e.g. Euclidean(n) for a box prior)."
        ) from err
