"""The ratio-estimator base class, re-exported from :mod:`sbi_manifold.estimator`.

Its canonical home is :mod:`sbi_manifold.estimator`, below both :mod:`sbi_manifold.nn` and
:mod:`sbi_manifold.inference`; this module keeps the older import path working.
"""

from sbi_manifold.estimator import (
    RatioEstimator,
    batch_shape_of,
    broadcast_leading,
    broadcast_theta_embedding,
)

__all__ = ["RatioEstimator", "broadcast_theta_embedding", "broadcast_leading", "batch_shape_of"]
