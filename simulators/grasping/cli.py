r"""``sbi-grasp``: generate data, train the ratio estimator, evaluate and show grasps.

Subcommands::

    sbi-grasp generate --out runs/data --scenes 80 --grasps 64
    sbi-grasp train    --data runs/data --out runs/model --ensemble 3 --epochs 20
    sbi-grasp evaluate --model runs/model --out runs/eval --scenes 15
    sbi-grasp grasp    --model runs/model --seed 7 --out grasp.png

This module only parses arguments; the stages are :mod:`simulators.grasping.data.generate`,
:mod:`simulators.grasping.training`, :mod:`simulators.grasping.planning` and
:mod:`simulators.grasping.evaluate`, where the protocols are described.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from simulators.grasping.data.generate import generate_dataset
from simulators.grasping.data.shards import DatasetConfig
from simulators.grasping.evaluate import EvalConfig, evaluate_model, format_results
from simulators.grasping.network import load_model
from simulators.grasping.planning import METHODS, grasp_posterior, plan_grasp, scene_context
from simulators.grasping.simulator import GraspSimulator
from simulators.grasping.training import TrainOptions, train_model
from simulators.grasping.vis import plot_tsdf_slices, render_grasp

__all__ = ["main"]


# ------------------------------------------------------------------------------- commands
def _cmd_generate(args) -> None:
    config = DatasetConfig(
        object_set=args.object_set,
        num_scenes=args.scenes,
        grasps_per_scene=args.grasps,
        scenes_per_shard=args.shard_size,
        seed=args.seed,
        object_scale=args.object_scale,
        fit_objects=args.fit_objects,
    )
    summary = generate_dataset(
        args.out,
        config,
        show_progress=not args.quiet,
        executor=args.executor,
        workers=args.workers,
        address=args.address,
    )
    print(json.dumps({k: v for k, v in summary.items() if k != "skipped_seeds"}, indent=2))


def _cmd_train(args) -> None:
    options = TrainOptions(
        ensemble=args.ensemble,
        epochs=args.epochs,
        batch_size=args.batch_size,
        learning_rate=args.lr,
        stop_after_epochs=args.patience,
        seed=args.seed,
        rotations=args.rotations,
    )
    train_model(args.data, args.out, options, show_progress=not args.quiet)
    print(f"model written to {args.out}")


def _eval_config(args, **overrides) -> EvalConfig:
    values = dict(
        object_set=args.object_set,
        num_init_samples=args.num_init,
        num_iter=args.iters,
        optimizer=args.optimizer,
        max_recomputes=args.recomputes,
    )
    values.update(overrides)
    return EvalConfig(**values)


def _cmd_evaluate(args) -> None:
    estimator, net_config = load_model(args.model)
    config = _eval_config(
        args, num_scenes=args.scenes, seed=args.seed, baseline_grasps=args.baseline_grasps
    )
    results = evaluate_model(
        estimator, net_config, config, out=args.out, show_progress=not args.quiet
    )
    print(format_results(results["summary"]))


def _cmd_grasp(args) -> None:

    estimator, net_config = load_model(args.model)
    posterior = grasp_posterior(estimator, net_config)
    config = _eval_config(args)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with GraspSimulator(args.object_set) as sim:
        scene = sim.sample_scene(args.seed)
        for attempt in range(config.max_recomputes + 1):  # recompute on pre-grasp collision
            h = plan_grasp(
                posterior, scene_context(scene), args.method, config, seed=args.seed * 100 + attempt
            )
            if sim.simulate(h, scene).reason != "collision":
                break
        outcome = render_grasp(sim, scene, h, out)
    tsdf_png = plot_tsdf_slices(
        scene.volume,
        out.with_name(out.stem + "_tsdf.png"),
        title=f"TSDF of scene {args.seed} ({scene.latent.object_name})",
    )
    print(
        f"{args.method} grasp h = {np.round(h, 4).tolist()} -> {outcome.reason} (attempt "
        f"{attempt + 1}); wrote {out} and {tsdf_png}"
    )


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sbi-grasp",
        description="Bayesian grasping by neural ratio estimation: generate "
        "training data, train the ratio estimator, evaluate planned grasps, show one grasp.",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    g = sub.add_parser("generate", help="simulate scenes and prior grasps into shards")
    g.add_argument("--out", required=True, help="dataset folder (resumed if it exists)")
    g.add_argument("--object-set", default="train")
    g.add_argument("--scenes", type=int, default=80, help="scene seeds to simulate")
    g.add_argument("--grasps", type=int, default=64, help="prior grasps per scene")
    g.add_argument("--shard-size", type=int, default=10, help="scenes per shard file")
    g.add_argument("--seed", type=int, default=0, help="base seed of the scenes")
    g.add_argument("--object-scale", type=float, default=1.0, help="length factor of a folder")
    g.add_argument(
        "--fit-objects", action="store_true", help="fit a folder's objects to the hand's sizes"
    )
    g.add_argument("--executor", choices=("local", "ray"), default="local")
    g.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    g.add_argument("--address", default=None, help="Ray cluster address (--executor ray)")
    g.set_defaults(run=_cmd_generate)

    t = sub.add_parser("train", help="train the ratio-estimator ensemble")
    t.add_argument("--data", required=True, help="dataset folder written by generate")
    t.add_argument("--out", required=True, help="model folder (finished members are reused)")
    t.add_argument("--ensemble", type=int, default=3, help="ensemble members")
    t.add_argument("--epochs", type=int, default=20, help="epochs per member at most")
    t.add_argument("--batch-size", type=int, default=256, help="grasps per step")
    t.add_argument("--lr", type=float, default=1e-3, help="Adam's learning rate")
    t.add_argument("--patience", type=int, default=5, help="early-stopping patience (epochs)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument(
        "--rotations",
        type=int,
        choices=(1, 2, 4),
        default=4,
        help="augment with the scenes turned by multiples of 360/R degrees",
    )
    t.set_defaults(run=_cmd_train)

    for name, helptext in (
        ("evaluate", "MAP/MLE grasps on unseen scenes, success rates"),
        ("grasp", "plan and render one grasp (PNG)"),
    ):
        e = sub.add_parser(name, help=helptext)
        e.add_argument("--model", required=True, help="model folder written by train")
        e.add_argument("--object-set", default="test")
        e.add_argument("--num-init", type=int, default=1000, help="prior draws scored")
        e.add_argument("--iters", type=int, default=300, help="Riemannian steps")
        e.add_argument(
            "--optimizer",
            choices=("sgd", "adam"),
            default="sgd",
            help="sgd: the paper's plain gradient steps; adam: Riemannian Adam",
        )
        e.add_argument(
            "--recomputes",
            type=int,
            default=3,
            help="replans after a collision at the pre-grasp pose",
        )
        if name == "evaluate":
            e.add_argument("--out", default=None)
            e.add_argument("--scenes", type=int, default=15)
            e.add_argument("--seed", type=int, default=1000)
            e.add_argument("--baseline-grasps", type=int, default=32)
            e.set_defaults(run=_cmd_evaluate)
        else:
            e.add_argument("--out", default="grasp.png")
            e.add_argument("--seed", type=int, default=0)
            e.add_argument("--method", choices=METHODS, default="map")
            e.set_defaults(run=_cmd_grasp)
    for p in sub.choices.values():
        p.add_argument(
            "--threads",
            type=int,
            default=1,
            help="torch threads (1 is fastest for these small networks on 2 cores)",
        )
        p.add_argument("--quiet", action="store_true", help="no progress bars")
    return parser


def main(argv: Sequence[str] | None = None) -> None:
    """Entry point of ``sbi-grasp``."""
    args = _parser().parse_args(argv)
    torch.set_num_threads(max(1, args.threads))
    args.run(args)


if __name__ == "__main__":
    main()
