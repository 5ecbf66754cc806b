"""Amortised neural ratio estimation on manifolds: training, ensembles and posteriors."""

from sbi_manifold.inference.checkpoint import load_estimator, save_estimator
from sbi_manifold.inference.ensemble import EnsembleRatioEstimator
from sbi_manifold.inference.estimator import RatioEstimator
from sbi_manifold.inference.nre import BNRELoss, ManifoldNRE, NRELoss, TrainingHistory
from sbi_manifold.inference.posterior import ManifoldPosterior
from sbi_manifold.inference.sbi_adapter import SBIRatioEstimator

__all__ = [
    "RatioEstimator",
    "ManifoldNRE",
    "NRELoss",
    "BNRELoss",
    "TrainingHistory",
    "EnsembleRatioEstimator",
    "SBIRatioEstimator",
    "save_estimator",
    "load_estimator",
    "ManifoldPosterior",
]
