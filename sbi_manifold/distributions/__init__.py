"""Distributions on manifolds: power-spherical laws, mixtures, uniforms, products, conditionals.

All are ``torch.distributions.Distribution`` subclasses with a 1-D ``event_shape`` (D,), a
``support`` and a ``manifold``; see each module for the mathematics.
"""

from sbi_manifold.distributions.conditional import (
    ConditionalPrior,
    ConstantConditionalPrior,
    as_conditional,
    check_conditional_prior,
    is_conditional_prior,
)
from sbi_manifold.distributions.constraints import ProductConstraint, SphereConstraint, sphere
from sbi_manifold.distributions.mixture import PowerSphericalMixture
from sbi_manifold.distributions.power_spherical import (
    PowerSpherical,
    power_spherical_log_normalizer,
)
from sbi_manifold.distributions.product import ProductDistribution, manifold_of
from sbi_manifold.distributions.support import project_box, support_box, without_validation
from sbi_manifold.distributions.uniform import HypersphericalUniform, UniformBox

__all__ = [
    "PowerSpherical",
    "PowerSphericalMixture",
    "HypersphericalUniform",
    "UniformBox",
    "ProductDistribution",
    "ConditionalPrior",
    "ConstantConditionalPrior",
    "as_conditional",
    "is_conditional_prior",
    "check_conditional_prior",
    "manifold_of",
    "power_spherical_log_normalizer",
    "SphereConstraint",
    "ProductConstraint",
    "sphere",
    "support_box",
    "project_box",
    "without_validation",
]
