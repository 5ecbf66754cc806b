r"""Networks for ratio estimation on manifolds.

- :mod:`~sbi_manifold.nn.features`: the feature maps :math:`\phi(\theta)` through which a point
  of a product manifold enters a network (z-scored or box-rescaled Euclidean coordinates, unit
  vectors of spheres, sign-invariant features of unit quaternions).
- :mod:`~sbi_manifold.nn.layers`: fitted z-scoring and a residual MLP.
- :mod:`~sbi_manifold.nn.ratio_network`: :class:`RatioNetwork`, the default estimator of
  :math:`\log r(\theta, x \mid c)`, and its config.

Their public names are importable from ``sbi_manifold.nn``.
"""

from sbi_manifold.nn.features import (
    ParameterFeatures,
    manifold_factor_kinds,
    quaternion_outer_features,
    quaternion_rotation_features,
)
from sbi_manifold.nn.layers import ResidualMLP, Standardize
from sbi_manifold.nn.ratio_network import RatioNetwork, RatioNetworkConfig

__all__ = [
    "quaternion_outer_features",
    "quaternion_rotation_features",
    "manifold_factor_kinds",
    "ParameterFeatures",
    "Standardize",
    "ResidualMLP",
    "RatioNetworkConfig",
    "RatioNetwork",
]
