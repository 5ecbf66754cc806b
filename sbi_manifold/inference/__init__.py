"""Amortised neural ratio estimation on manifolds: training, ensembles and posteriors."""

import importlib

from sbi_manifold.inference.estimator import RatioEstimator

__all__ = ["RatioEstimator", "ManifoldNRE", "EnsembleRatioEstimator", "ManifoldPosterior"]

_LAZY = {
    "ManifoldNRE": "sbi_manifold.inference.nre",
    "EnsembleRatioEstimator": "sbi_manifold.inference.ensemble",
    "ManifoldPosterior": "sbi_manifold.inference.posterior",
}


def __getattr__(name: str):
    # Imported on first use so that importing one part never requires every other part.
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'sbi_manifold.inference' has no attribute {name!r}")
