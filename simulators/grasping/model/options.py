"""The options of a training run of the grasp ensemble (``sbi-grasp train``), checked when
they are made: a bad value is refused before any data is read or any file is written."""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["TrainOptions"]


@dataclass(frozen=True)
class TrainOptions:
    """Training of the ensemble.

    Args:
        ensemble: members (4 in the paper); member i uses seed ``seed + i``.
        epochs: epochs per member at most (the step size is cosine-annealed over them).
        scenes_per_batch: U, whole scenes per gradient step (U x M positives).
        learning_rate: Adam's initial step size; annealed to 1% of it.
        weight_decay: Adam's L2 penalty.
        stop_after_epochs: early stopping patience on the validation figure of ``stop_on``
            (the best epoch's weights are kept).
        stop_on: ``"loss"`` (the validation NRE loss, lowest) or ``"auc"`` (the validation
            within-scene AUC of :mod:`simulators.grasping.model.ranking`, highest): the figure
            that chooses the epoch kept and stops training. Both are recorded every epoch.
        validation_fraction: share of the scenes held out (split by the member's seed).
        loss: ``"nre"`` or ``"bnre"``.
        rotate: one random quarter turn about the vertical per scene and epoch.
        position_noise, orientation_noise: standard deviations (m, rad) of Gaussian noise added
            to every grasp (positive and negative) at every step: a smoothing of
            p(S | h, V) over neighbouring hand configurations (0: off).
        negatives: ``"sampled"`` (the outcome of one other trial of the scene per grasp and
            step) or ``"expected"`` (both outcomes, weighted by their frequencies among the
            scene's other trials; module docstring).
        volume_dtype: ``"float32"`` or ``"float16"`` storage of the volumes in memory.
        clip_max_norm: gradient-norm clipping (None: off).
        seed: base seed.
    """

    ensemble: int = 4
    epochs: int = 30
    scenes_per_batch: int = 32
    learning_rate: float = 1e-3
    weight_decay: float = 0.0
    stop_after_epochs: int = 8
    stop_on: str = "loss"
    validation_fraction: float = 0.1
    loss: str = "nre"
    rotate: bool = True
    position_noise: float = 0.0
    orientation_noise: float = 0.0
    negatives: str = "sampled"
    volume_dtype: str = "float32"
    clip_max_norm: float | None = 5.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("ensemble", "epochs", "scenes_per_batch", "stop_after_epochs"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.loss not in ("nre", "bnre"):
            raise ValueError(f"loss must be 'nre' or 'bnre', got {self.loss!r}")
        if self.stop_on not in ("loss", "auc"):
            raise ValueError(f"stop_on must be 'loss' or 'auc', got {self.stop_on!r}")
        if self.negatives not in ("sampled", "expected"):
            raise ValueError(f"negatives must be 'sampled' or 'expected', got {self.negatives!r}")
        if self.volume_dtype not in ("float32", "float16"):
            raise ValueError(f"volume_dtype must be float32 or float16, got {self.volume_dtype!r}")
        if not (math.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise ValueError(f"learning_rate must be a positive number, got {self.learning_rate}")
        for name in ("weight_decay", "position_noise", "orientation_noise"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a number >= 0, got {value}")
        if self.clip_max_norm is not None and not self.clip_max_norm > 0:
            raise ValueError(f"clip_max_norm must be > 0 or None, got {self.clip_max_norm}")
        if not 0.0 < self.validation_fraction < 1.0:
            raise ValueError(
                f"validation_fraction must be in (0, 1), got {self.validation_fraction}"
            )
        if self.position_noise < 0 or self.orientation_noise < 0:
            raise ValueError("position_noise and orientation_noise must be >= 0")
