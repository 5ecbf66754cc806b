"""Bayesian grasping end to end on the shipped model: plan grasps on unseen scenes and run them.

1. Load the ensemble shipped with the package (``GraspPlanner.pretrained()``: 4 ratio
   estimators log r(S | h, V), the paper's d_phi, trained by ``sbi-grasp train``; see its card,
   ``simulators/grasping/models/grasp/MODEL.md``). With ``--train``, instead generate a small
   dataset and train a small ensemble from scratch (minutes, and a much weaker model).
2. On ``--scenes`` unseen scenes of the "test" objects, plan grasps from
   p(h | S = 1, V) ~ r p: the MAP (1000 prior draws; the ascent, at most 100 Riemannian steps
   of 0.008 / 0.005, ended once 20 gain no more than 1e-4, starts from the draw ranked highest
   by r and its result is kept only if r rates it at least as high: ``PlanConfig``'s
   defaults; the paper's protocol is
   ``planning.PAPER_PROTOCOL``), the MLE (without
   the prior), the best of the 1000 draws ranked by r, a random prior draw, and the geometric
   baseline (top-down at the centroid, across the principal axis); execute each in the
   simulator, recompute after a collision (at most 3 times), and print the success rates with
   95% Wilson intervals.
3. Save pictures of MAP grasps before and after the lift under ``runs/demo/``.

Every stage is seeded and resumes from ``runs/demo/`` (delete it to start afresh). Run it with
``make demo`` or ``python examples/grasping.py [--scenes 30] [--train] [--hand parallel_jaw]``
(``--hand``: the hand, "robotiq_3f" or "parallel_jaw"; a hand without a shipped model needs
``--train``).
"""

# ruff: noqa: E402
import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch/open3d load OpenMP

import argparse
import time
from pathlib import Path

import torch

from simulators.grasping import GraspPlanner, GraspSimulator
from simulators.grasping.data.generate import generate_dataset
from simulators.grasping.data.shards import DatasetConfig
from simulators.grasping.evaluate import EvalConfig, evaluate_planner
from simulators.grasping.hand.hands import get_hand
from simulators.grasping.hand.version import trial_version
from simulators.grasping.model.network import GraspNetworkConfig
from simulators.grasping.model.training import TrainOptions, train_model
from simulators.grasping.planning import PlanConfig
from simulators.grasping.results import format_results


def _parse() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", default="runs/demo")
    p.add_argument("--scenes", type=int, default=30, help="unseen test scenes")
    p.add_argument(
        "--iters",
        type=int,
        default=PlanConfig().num_iter,
        help="Riemannian steps of MAP and MLE (paper: 300)",
    )
    p.add_argument("--pictures", type=int, default=3, help="scenes drawn before/after the lift")
    p.add_argument("--train", action="store_true", help="train a small model from scratch")
    p.add_argument("--train-scenes", type=int, default=80, help="with --train")
    p.add_argument("--ensemble", type=int, default=2, help="with --train")
    p.add_argument("--epochs", type=int, default=15, help="with --train")
    p.add_argument("--threads", type=int, default=1, help="torch threads (1 is fastest here)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--hand", default="robotiq_3f", help="robotiq_3f or parallel_jaw")
    args = p.parse_args()
    least = {"scenes": 1, "iters": 0, "pictures": 0, "train_scenes": 1, "ensemble": 1,
             "epochs": 1, "threads": 1, "seed": 0}  # fmt: skip
    for name, low in least.items():
        if getattr(args, name) < low:
            p.error(f"--{name.replace('_', '-')} must be >= {low}, got {getattr(args, name)}")
    return args


def _stage(title: str) -> float:
    print(f"\n== {title}", flush=True)
    return time.perf_counter()


def _small_model(args, out: Path) -> GraspPlanner:
    """Generate ``--train-scenes`` scenes x 64 grasps and train ``--ensemble`` members."""
    t = _stage(f"training data: {args.train_scenes} scenes x 64 prior grasps -> {out / 'data'}")
    config = DatasetConfig(
        num_scenes=args.train_scenes,
        grasps_per_scene=64,
        seed=args.seed,
        trial_version=trial_version(hand=args.hand),
    )
    summary = generate_dataset(out / "data", config)
    print(f"{summary['grasps']} grasps, {summary['success_rate']:.1%} successful "
          f"({time.perf_counter() - t:.0f} s)")  # fmt: skip
    t = _stage(
        f"training {args.ensemble} members (at most {args.epochs} epochs) -> {out / 'model'}"
    )
    options = TrainOptions(ensemble=args.ensemble, epochs=args.epochs, seed=args.seed)
    network = GraspNetworkConfig.for_hand(args.hand)
    train_model(out / "data", out / "model", options, config=network)
    print(f"({time.perf_counter() - t:.0f} s)")
    return GraspPlanner.load(out / "model")


def main() -> None:
    args = _parse()
    torch.set_num_threads(args.threads)
    get_hand(args.hand)  # an unknown hand: the error lists the known ones
    folder = ("trained" if args.train else "pretrained") + (
        "" if args.hand == "robotiq_3f" else f"_{args.hand}"
    )
    out = Path(args.out) / folder
    start = time.perf_counter()
    if args.train:
        planner = _small_model(args, out)
    else:
        try:
            planner = GraspPlanner.pretrained(hand=args.hand)
        except FileNotFoundError as err:
            raise SystemExit(f"{err}\nor run this demo with --train") from None
        print(f"shipped model of the hand {args.hand} (see its MODEL.md)")

    t = _stage(f"planning and executing grasps on {args.scenes} unseen 'test' scenes")
    config = EvalConfig(
        object_set="test",
        num_scenes=args.scenes,
        seed=1000 + args.seed,
        calibration_grasps=0,
        plan=PlanConfig(num_iter=args.iters),
    )
    model_id = "pretrained" if not args.train else str(out / "model")
    results = evaluate_planner(planner, config, out=out / "eval", model_id=model_id)
    print(format_results(results["summary"]))
    print(f"({time.perf_counter() - t:.0f} s)")

    t = _stage(f"pictures of MAP grasps before and after the lift -> {out}")
    _pictures(results, config, out, args.pictures, planner.network_config.hand)
    print(f"({time.perf_counter() - t:.0f} s)")
    print(_interpretation(results["summary"]))
    print(f"total time {time.perf_counter() - start:.0f} s")


def _interpretation(s: dict) -> str:
    """What the table means, in words that follow the measured numbers."""
    m = s["methods"]
    if not s["scenes"]:
        return "no test scene could be evaluated"
    n = s["scenes"]
    ci = m["map"]["final_ci"]
    return "\n".join([
        "",
        "What the numbers mean:",
        f"- {n} scenes: each moves a rate by {1 / n:.0%}, and the 95% intervals (MAP: "
        f"{ci[0]:.0%}-{ci[1]:.0%}) overlap unless two methods differ a lot; "
        "`sbi-grasp evaluate` on 500 scenes per object set separates them (the model card's "
        "table). The paper reports 91% (MAP) and 87.3% (MLE) in simulation.",
        f"- A random prior draw succeeds {m['prior']['final_rate']:.0%} of the time: the base "
        "rate the learned ratio has to improve on; the geometric baseline "
        f"({m['geometric']['final_rate']:.0%}) is what a practitioner would try first.",
    ])  # fmt: skip


def _pictures(results: dict, config: EvalConfig, out: Path, count: int, hand: str) -> None:
    """Before/after-the-lift pictures of the MAP grasps of the first ``count`` scenes."""
    from simulators.grasping.vis import render_grasp

    records = [r for r in results["scenes"] if r["status"] == "ok"][:count]
    with GraspSimulator(config.object_set, hand=hand) as sim:
        for record in records:
            scene = sim.sample_scene(record["seed"])
            path = out / f"map_grasp_{record['seed']}.png"
            outcome = render_grasp(sim, scene, record["map"]["attempts"][-1]["h"], path)
            print(f"{path}: MAP grasp on {scene.latent.object_name} -> {outcome.reason}")


if __name__ == "__main__":
    main()
