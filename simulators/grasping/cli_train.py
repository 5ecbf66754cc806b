"""The training options of ``sbi-grasp train`` (:mod:`simulators.grasping.cli`) and the
``TrainOptions`` they describe."""

from __future__ import annotations

import argparse

from simulators.grasping.model.options import TrainOptions

__all__ = ["add_train_options", "train_options_from_args"]


def add_train_options(parser: argparse.ArgumentParser) -> None:
    """The fields of ``TrainOptions`` as options of ``parser``."""
    add = parser.add_argument
    add("--ensemble", type=int, default=4, help="ensemble members (the paper's 4)")
    add("--epochs", type=int, default=30, help="epochs per member at most")
    add("--scenes-per-batch", type=int, default=32, help="whole scenes per step")
    add("--lr", type=float, default=1e-3, help="Adam's initial learning rate")
    add("--weight-decay", type=float, default=0.0, help="Adam's L2 penalty")
    add("--patience", type=int, default=8, help="early-stopping patience (epochs)")
    add(
        "--stop-on", choices=("loss", "auc"), default="loss",
        help="the validation figure that stops training and picks the epoch kept: the lowest "
        "NRE loss, or the highest within-scene AUC",
    )  # fmt: skip
    add("--loss", choices=("nre", "bnre"), default="nre")
    add("--no-rotate", action="store_true", help="no random quarter turns")
    add("--position-noise", type=float, default=0.0, help="std of noise on x (m)")
    add("--orientation-noise", type=float, default=0.0, help="std of noise on q (rad)")
    add(
        "--negatives", choices=("sampled", "expected"), default="sampled",
        help="one other trial's outcome per grasp, or both outcomes weighted by the scene's rate",
    )  # fmt: skip
    add("--volume-dtype", choices=("float32", "float16"), default="float32")
    add("--seed", type=int, default=0, help="base seed (member i uses seed + i)")


def train_options_from_args(args: argparse.Namespace) -> TrainOptions:
    """The ``TrainOptions`` of the parsed ``args`` (:func:`add_train_options`)."""
    return TrainOptions(
        ensemble=args.ensemble,
        epochs=args.epochs,
        scenes_per_batch=args.scenes_per_batch,
        learning_rate=args.lr,
        weight_decay=args.weight_decay,
        stop_after_epochs=args.patience,
        stop_on=args.stop_on,
        loss=args.loss,
        rotate=not args.no_rotate,
        position_noise=args.position_noise,
        orientation_noise=args.orientation_noise,
        negatives=args.negatives,
        volume_dtype=args.volume_dtype,
        seed=args.seed,
    )
