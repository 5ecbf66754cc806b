"""Amortised neural ratio estimation on manifolds: training, ensembles and posteriors."""

from sbi_manifold.estimator import RatioEstimator, broadcast_theta_embedding
from sbi_manifold.inference.checkpoint import load_estimator, save_estimator
from sbi_manifold.inference.ensemble import EnsembleRatioEstimator
from sbi_manifold.inference.losses import BNRELoss, ContrastiveNRELoss, NRELoss
from sbi_manifold.inference.nre import ManifoldNRE
from sbi_manifold.inference.posterior import ManifoldPosterior
from sbi_manifold.inference.sbi_adapter import SBIRatioEstimator
from sbi_manifold.inference.training import TrainConfig, TrainingHistory

__all__ = [
    "RatioEstimator",
    "broadcast_theta_embedding",
    "ManifoldNRE",
    "NRELoss",
    "BNRELoss",
    "ContrastiveNRELoss",
    "TrainConfig",
    "TrainingHistory",
    "EnsembleRatioEstimator",
    "SBIRatioEstimator",
    "save_estimator",
    "load_estimator",
    "ManifoldPosterior",
]
