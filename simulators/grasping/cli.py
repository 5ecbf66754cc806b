r"""``sbi-grasp``: generate data, train the ratio estimator, evaluate and show grasps.

Subcommands::

    sbi-grasp generate --out runs/data --scenes 80 --grasps 64
    sbi-grasp train    --data runs/data --out runs/model --ensemble 4 --epochs 30 [--device cuda]
    sbi-grasp evaluate --model runs/model --object-set test pybullet:objects --scenes 200
    sbi-grasp evaluate --model runs/model --out runs/eval --rescore   (records, new calibration)
    sbi-grasp calibrate --model runs/model --object-set val --scenes 300
    sbi-grasp grasp    --model runs/model --seed 7 --out grasp.png
    sbi-grasp grasp    --depth DIR [--depth-unit mm] --out grasp.png   (a real camera's views)

Without ``--model``, ``evaluate`` and ``grasp`` use the shipped ensemble. ``--hand`` picks the
hand (``hand.hands``: "robotiq_3f", the default, or "parallel_jaw"): ``generate`` labels with
its trial, ``train`` builds its network (and refuses another hand's data), ``evaluate`` and
``grasp`` take its shipped ensemble, or check that ``--model`` is that hand's.

This module only parses arguments; the stages are :mod:`simulators.grasping.data.generate`,
:mod:`simulators.grasping.model.training`, :mod:`simulators.grasping.planning` and
:mod:`simulators.grasping.evaluate`, where the protocols are described.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from simulators.grasping.calibrate import calibrate_planner, describe
from simulators.grasping.cli_plan import add_plan_options, planner_from_args
from simulators.grasping.cli_train import add_train_options, train_options_from_args
from simulators.grasping.cli_types import hand_view, shard_range
from simulators.grasping.context import tsdf_context
from simulators.grasping.data.generate import generate_dataset
from simulators.grasping.data.shards import DatasetConfig
from simulators.grasping.evaluate import (
    RECOMPUTE_ON,
    EvalConfig,
    evaluate_planner,
    rescore_evaluation,
)
from simulators.grasping.hand.hands import DEFAULT_HAND
from simulators.grasping.hand.version import trial_version
from simulators.grasping.model.card import ship_model, write_model_card
from simulators.grasping.model.files import write_calibration
from simulators.grasping.model.network import GraspNetworkConfig
from simulators.grasping.model.training import train_model
from simulators.grasping.perception.folder import tsdf_from_folder
from simulators.grasping.plan_config import METHODS
from simulators.grasping.results import EVAL_METHODS, PLANNING_METHODS, format_results, write_report
from simulators.grasping.simulator import GraspSimulator
from simulators.grasping.vis import plot_grasp_on_tsdf, plot_tsdf_slices, render_grasp
from simulators.grasping.world.objects import object_set as check_object_set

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
        trial_version=trial_version(hand=args.hand or DEFAULT_HAND),
    )
    summary = generate_dataset(
        args.out,
        config,
        shards=shard_range(args.shards),
        show_progress=not args.quiet,
        executor=args.executor,
        workers=args.workers,
        address=args.address,
    )
    print(json.dumps({k: v for k, v in summary.items() if k != "skipped_seeds"}, indent=2))


def _cmd_train(args) -> None:
    options = train_options_from_args(args)
    done = train_model(
        args.data,
        args.out,
        options,
        device=args.device,
        epoch_budget=args.epoch_budget,
        show_progress=not args.quiet,
        allow_incomplete=args.allow_incomplete,
        members=args.members,
        max_scenes=args.scenes,
        config=GraspNetworkConfig.for_hand(
            args.hand or DEFAULT_HAND, outcome_input=args.outcome_input, **hand_view(args.hand_view)
        ),
        trial=args.trial_version,
        workers=args.workers,
    )
    if done is not None:
        print(f"model written to {args.out}")
    elif args.members is None:
        print("stopped; run again to resume")


def _eval_config(args, planner, object_set: str, methods, calibration_grasps: int) -> EvalConfig:
    """The evaluation protocol of ``evaluate`` and ``calibrate`` on one object set."""
    return EvalConfig(
        object_set=object_set,
        num_scenes=args.scenes,
        seed=args.seed,
        methods=tuple(methods),
        max_recomputes=args.recomputes,
        calibration_grasps=calibration_grasps,
        arm=args.arm,
        plan=planner.config,
        reach_aware=args.reach_aware,
    )


def _cmd_evaluate(args) -> None:
    for name in args.object_set:  # every set is checked before the first is evaluated
        check_object_set(name)
    planner = planner_from_args(args)
    results = {}
    for object_set in args.object_set:
        folder = Path(args.out) / object_set.replace(":", "_").replace("/", "_")
        if args.rescore:  # the records as they are, read through the current calibration
            results[object_set] = rescore_evaluation(planner, folder, not args.quiet)
        else:
            config = _eval_config(args, planner, object_set, args.methods, args.calibration_grasps)
            model_id = str(Path(args.model).resolve()) if args.model else "pretrained"
            results[object_set] = evaluate_planner(
                planner, config, out=folder, model_id=model_id, show_progress=not args.quiet
            )
        print(format_results(results[object_set]["summary"], f"### {object_set}\n"), flush=True)
    paths = write_report(results, args.report or args.out, header=args.title)
    print(f"wrote {paths['md']}, {paths['json']} and {paths['plot']}")


def _cmd_calibrate(args) -> None:
    check_object_set(args.object_set)
    planner = planner_from_args(args)
    config = _eval_config(args, planner, args.object_set, [args.method], calibration_grasps=0)
    model_id = str(Path(args.model).resolve())
    calibration, report = calibrate_planner(
        planner, config, out=args.out, model_id=model_id, show_progress=not args.quiet
    )
    (Path(args.out) / "calibration.json").write_text(
        json.dumps({"calibration": calibration.to_dict(), **report}, indent=2)
    )
    write_calibration(args.model, calibration)
    print(describe(calibration, report))
    print(f"stored in {Path(args.model) / 'model.json'}; the fit is in {args.out}")


def _cmd_grasp(args) -> None:
    if args.depth is None:
        check_object_set(args.object_set)
    planner = planner_from_args(args)
    out = Path(args.out)
    if args.depth is not None:  # a real camera: depth images -> TSDF -> grasp, no simulator
        volume = tsdf_from_folder(args.depth, args.depth_unit, planner.network_config.resolution)
        out.parent.mkdir(parents=True, exist_ok=True)
        planned = planner.plan_from_tsdf(volume, args.method, seed=args.seed)
        chosen = args.method in PLANNING_METHODS  # a random prior draw keeps the raw p
        p = float(planner.success_probability(planned.h, tsdf_context(volume), planned=chosen))
        plot_grasp_on_tsdf(volume, planned.h, out, f"{args.method} grasp from {args.depth}")
        print(f"{args.method} grasp h = {np.round(planned.h, 4).tolist()} (x, y, z in m; "
              f"qw, qx, qy, qz); log r = {planned.log_r:.3f}, predicted p(success) = {p:.2f}; "
              f"wrote {out}")  # fmt: skip
        return
    out.parent.mkdir(parents=True, exist_ok=True)
    with GraspSimulator(args.object_set, hand=planner.network_config.hand) as sim:
        scene = sim.sample_scene(args.seed)
        for attempt in range(args.recomputes + 1):  # recompute on a foreseeable failure
            planned = planner.plan(scene, args.method, seed=args.seed * 10 + attempt)
            if sim.simulate(planned.h, scene).reason not in RECOMPUTE_ON:
                break
        outcome = render_grasp(sim, scene, planned.h, out)
    tsdf_png = plot_tsdf_slices(
        scene.volume,
        out.with_name(out.stem + "_tsdf.png"),
        title=f"TSDF of scene {args.seed} ({scene.latent.object_name})",
    )
    print(
        f"{args.method} grasp h = {np.round(planned.h, 4).tolist()}, log r = {planned.log_r:.3f}"
        f" -> {outcome.reason} (attempt {attempt + 1}); wrote {out} and {tsdf_png}"
    )


def _cmd_card(args) -> None:
    path = write_model_card(args.model, args.evaluation, args.command, args.notes)
    print(f"wrote {path}")
    if args.ship:
        print(f"shipped to {ship_model(args.model)}")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sbi-grasp",
        description="Bayesian grasping by neural ratio estimation: generate "
        "training data, train the ratio estimator, evaluate planned grasps, show one grasp.",
    )
    sub = parser.add_subparsers(dest="subcommand", required=True)

    g = sub.add_parser("generate", help="simulate scenes and prior grasps into shards")
    g.add_argument("--out", required=True, help="dataset folder (resumed if it exists)")
    g.add_argument("--object-set", default="train")
    g.add_argument("--scenes", type=int, default=80, help="scene seeds to simulate")
    g.add_argument("--grasps", type=int, default=64, help="prior grasps per scene")
    g.add_argument("--shard-size", type=int, default=10, help="scenes per shard file")
    g.add_argument("--seed", type=int, default=0, help="base seed of the scenes")
    g.add_argument("--object-scale", type=float, default=1.0, help="length factor of a folder")
    g.add_argument(
        "--shards", default=None,
        help="START:STOP: write only these shards (one range per machine, so that two machines "
        "never write the same shard)",
    )  # fmt: skip
    g.add_argument(
        "--fit-objects", action="store_true", help="fit a folder's objects to the hand's sizes"
    )
    g.add_argument(
        "--executor",
        choices=("local", "ray"),
        default="local",
        help="local: a process pool on this machine; ray: Ray tasks (a cluster with --address)",
    )
    g.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    g.add_argument("--address", default=None, help="Ray cluster address (--executor ray)")
    g.set_defaults(run=_cmd_generate)

    t = sub.add_parser("train", help="train the ratio-estimator ensemble")
    t.add_argument("--data", required=True, help="dataset folder written by generate")
    t.add_argument("--out", required=True, help="model folder (finished members are reused)")
    add_train_options(t)
    t.add_argument("--device", default="cpu", help="cpu, cuda, cuda:1, ... (weights load on CPU)")
    t.add_argument("--epoch-budget", type=int, default=None, help="stop after N epochs (resume)")
    t.add_argument(
        "--allow-incomplete", action="store_true", help="train on the shards present so far"
    )
    t.add_argument(
        "--scenes", type=int, default=None,
        help="train on the first N scenes alone (their shards must be present)",
    )  # fmt: skip
    t.add_argument(
        "--outcome-input", action="store_true",
        help="S also enters the head's hidden layers (the architecture before outcome_input)",
    )  # fmt: skip
    t.add_argument("--hand-view", type=int, nargs="+", metavar="N",
                   help="hand view points per axis (default: the hand's; 0: none)")  # fmt: skip
    t.add_argument(
        "--trial-version", default=None,
        help="train on data labelled by this trial version (default: the simulator's trial)",
    )  # fmt: skip
    t.add_argument(
        "--members", type=int, nargs="+", default=None,
        help="train only these members (one process each, same --out); then run without it",
    )  # fmt: skip
    t.add_argument(
        "--workers", type=int, default=1,
        help="processes that rebuild the volumes missing from the dataset's cache",
    )  # fmt: skip
    t.set_defaults(run=_cmd_train)

    for name, helptext in (
        ("evaluate", "plan and execute grasps on unseen scenes: success rates, calibration"),
        ("calibrate", "fit the predicted success of planned grasps on held-out scenes"),
        ("grasp", "plan one grasp (simulated scene, or --depth images) and draw it"),
    ):
        e = sub.add_parser(name, help=helptext)
        add_plan_options(e, model_required=name == "calibrate")
        if name == "evaluate":
            e.add_argument("--object-set", nargs="+", default=["test"])
            e.add_argument("--out", default="runs/eval", help="per-scene records (resumed)")
            e.add_argument("--report", default=None, help="folder of the table and plot")
            e.add_argument("--title", default="", help="header of the markdown report")
            e.add_argument(
                "--rescore", action="store_true",
                help="report the records in --out through this model's calibration, with no "
                "planning and no trial (the model must be the one that planned them)",
            )  # fmt: skip
            e.add_argument("--scenes", type=int, default=200)
            e.add_argument("--seed", type=int, default=1000)
            e.add_argument("--methods", nargs="+", choices=EVAL_METHODS, default=EVAL_METHODS)
            e.add_argument("--calibration-grasps", type=int, default=16)
            e.add_argument("--arm", choices=("ur5",), default=None)
            e.add_argument(
                "--reach-aware", action="store_true",
                help="with --arm: plan with the arm's reach (IK and a path checked on the "
                "ranked draws and the ascended grasp)",
            )  # fmt: skip
            e.set_defaults(run=_cmd_evaluate)
        elif name == "calibrate":
            e.add_argument("--object-set", default="val", help="held-out scenes' objects")
            e.add_argument("--out", default="runs/calibrate", help="per-scene records (resumed)")
            e.add_argument("--scenes", type=int, default=300)
            e.add_argument("--seed", type=int, default=3000)
            e.add_argument("--method", choices=("map", "mle", "best_of_prior"), default="map")
            e.add_argument("--arm", choices=("ur5",), default=None)
            e.add_argument("--reach-aware", action="store_true", help="as for evaluate")
            e.set_defaults(run=_cmd_calibrate)
        else:
            e.add_argument("--object-set", default="test")
            e.add_argument("--out", default="grasp.png")
            e.add_argument("--seed", type=int, default=0)
            e.add_argument("--method", choices=METHODS, default="map")
            e.add_argument(
                "--depth",
                default=None,
                help="folder of depth images + cameras.json (depth_folder.py)",
            )
            e.add_argument("--depth-unit", choices=("m", "mm"), default="m")
            e.set_defaults(run=_cmd_grasp)
    c = sub.add_parser("card", help="write MODEL.md beside a trained model")
    c.add_argument("--model", required=True, help="model folder written by train")
    c.add_argument(
        "--evaluation", nargs="+", default=None,
        help="report JSONs written by evaluate (e.g. the floating hand's and the arm's)",
    )  # fmt: skip
    c.add_argument("--command", default="", help="the training command, as run")
    c.add_argument("--notes", default="")
    c.add_argument("--ship", action="store_true", help="copy it into the package's model folder")
    c.set_defaults(run=_cmd_card)
    for name, p in sub.choices.items():
        if name != "card":
            p.add_argument(
                "--hand", default=None,
                help="the hand: robotiq_3f (the default) or parallel_jaw (evaluate, grasp: the "
                "model's)",
            )  # fmt: skip
        p.add_argument(
            "--threads", type=int, default=1,
            help="torch threads (1 is fastest for these small networks on 2 cores)",
        )  # fmt: skip
        p.add_argument("--quiet", action="store_true", help="no progress bars")
        p.add_argument(
            "--debug", action="store_true", help="show the traceback of an error, not one line"
        )
    return parser


#: Errors of the user's making (a bad option, a missing or corrupt file): one line, no traceback.
USER_ERRORS = (ValueError, OSError)


def main(argv: Sequence[str] | None = None) -> None:
    """Entry point of ``sbi-grasp``.

    A user's error (:data:`USER_ERRORS`: a bad value, a missing, unreadable or corrupt file)
    ends the command with one line naming the problem on stderr and exit status 2, as
    argparse does for a bad option; ``--debug`` shows the traceback instead.
    """
    parser = _parser()
    args = parser.parse_args(argv)
    if args.threads < 1:
        parser.error(f"--threads must be >= 1, got {args.threads}")
    torch.set_num_threads(args.threads)
    try:
        args.run(args)
    except USER_ERRORS as err:
        if args.debug:
            raise
        print(f"sbi-grasp {args.subcommand}: error: {err}", file=sys.stderr)
        raise SystemExit(2) from None


if __name__ == "__main__":
    main()
