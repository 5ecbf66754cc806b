"""The planning options of ``sbi-grasp evaluate | calibrate | grasp``
(:mod:`simulators.grasping.cli`) and the planner they describe."""

from __future__ import annotations

import argparse

from simulators.grasping.hand.hands import DEFAULT_HAND, get_hand
from simulators.grasping.model.scores import SCORES
from simulators.grasping.plan_config import PlanConfig
from simulators.grasping.planning import GraspPlanner

__all__ = ["add_plan_options", "planner_from_args"]


def _tolerance(text: str) -> float | None:
    """``--stop-tolerance``: a number >= 0, or ``none``."""
    if text.lower() == "none":
        return None
    value = float(text)
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"must be >= 0 or 'none', got {text!r}")
    return value


def add_plan_options(parser: argparse.ArgumentParser, model_required: bool = False) -> None:
    """The model and the planning protocol (``PlanConfig``) as options of ``parser``."""
    if model_required:
        parser.add_argument("--model", required=True, help="model folder written by train")
    else:
        parser.add_argument("--model", default=None, help="model folder (default: the shipped one)")
    parser.add_argument("--num-init", type=int, default=1000, help="prior draws scored")
    parser.add_argument("--starts", type=int, default=1, help="best draws optimised")
    parser.add_argument(
        "--iters", type=int, default=PlanConfig().num_iter, help="Riemannian steps (at most)"
    )
    parser.add_argument(
        "--stop-tolerance", type=_tolerance, default=PlanConfig().stop_tolerance,
        help="end the steps once 20 have gained no more than this ('none': all --iters)",
    )  # fmt: skip
    parser.add_argument(
        "--optimizer", choices=("sgd", "adam"), default="sgd",
        help="sgd: the paper's plain gradient steps; adam: Riemannian Adam",
    )  # fmt: skip
    parser.add_argument(
        "--score", choices=SCORES, default="ensemble",
        help="members' log r combined by log-mean-exp (paper), mean or min",
    )  # fmt: skip
    parser.add_argument(
        "--keep-best-draw",
        action=argparse.BooleanOptionalAction,
        default=PlanConfig().keep_best_draw,
        help="never return an optimised grasp whose log r is below the best draw's "
        "(--no-keep-best-draw: the paper's, always return it)",
    )
    parser.add_argument(
        "--start", choices=("posterior", "ratio"), default=PlanConfig().start,
        help="ascent from the best draws by r x prior (the paper's) or by r",
    )  # fmt: skip
    parser.add_argument(
        "--smoothing", type=float, nargs=2, default=PlanConfig().smoothing,
        metavar=("M", "RAD"), help="hand-pose noise the MAP / MLE average their score over",
    )  # fmt: skip
    parser.add_argument(
        "--recomputes", type=int, default=3,
        help="replans after a failure the planner could foresee (collision)",
    )  # fmt: skip


def planner_from_args(args) -> GraspPlanner:
    """The planner the options ask for: ``--model``'s (checked to be ``--hand``'s) or the
    shipped one of ``--hand``, with the planning protocol of the options."""
    config = PlanConfig(
        num_init_samples=args.num_init,
        num_to_optimize=args.starts,
        num_iter=args.iters,
        stop_tolerance=args.stop_tolerance,
        optimizer=args.optimizer,
        score=args.score,
        keep_best_draw=args.keep_best_draw,
        start=args.start,
        smoothing=tuple(args.smoothing),
    )
    if args.hand is not None:
        get_hand(args.hand)  # an unknown hand: the error lists the known ones
    if args.model is None:
        return GraspPlanner.pretrained(config, hand=args.hand or DEFAULT_HAND)
    planner = GraspPlanner.load(args.model, config)
    if args.hand is not None and planner.network_config.hand != args.hand:
        raise ValueError(
            f"the model {args.model!r} plans for the hand {planner.network_config.hand!r}, "
            f"not {args.hand!r}"
        )
    return planner
