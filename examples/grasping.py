"""Bayesian grasping end to end, at laptop size: simulate -> store -> train -> infer -> evaluate.

1. Generate training data: scenes of the procedural "train" objects, each with M prior grasps
   h ~ p(h | V) simulated by the floating Robotiq 3-finger hand (S = 1: lifted and held).
2. Train an ensemble of ratio estimators log r(S | h, V) (the paper's d_phi: a 3D CNN on the
   40^3 TSDF and a 2 x 256 head) by NRE, negatives drawn from the conditional prior p(h | V).
3. On unseen scenes of the "test" objects, plan grasps from p(h | S = 1, V) ~ r p: the MAP
   (1000 prior draws, the best kept, 300 Riemannian steps of 0.008 / 0.005), the MLE (the same
   without the prior), the best of the 1000 prior draws ranked by r, and a random prior draw,
   and run them in the simulator. A planned grasp whose pre-grasp pose is in collision is
   recomputed (at most 3 times), standing in for the paper's recompute on planner failure.
4. Save a picture of one scene's MAP grasp and of its TSDF slices under runs/demo/.

Every stage is seeded and resumes from runs/demo/ (delete the folder to start afresh). Run it
with ``make demo`` or ``python examples/grasping.py [--scenes 80 --grasps 64 --ensemble 2]``.
"""

# ruff: noqa: E402
import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch/open3d load OpenMP

import argparse
import time
from pathlib import Path

import torch

from simulators.grasping.data.generate import generate_dataset
from simulators.grasping.data.shards import DatasetConfig
from simulators.grasping.evaluate import EvalConfig, evaluate_model, format_results
from simulators.grasping.network import GraspNetworkConfig
from simulators.grasping.training import TrainOptions, train_model


def _parse() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", default="runs/demo")
    p.add_argument("--scenes", type=int, default=80, help="training scenes")
    p.add_argument("--grasps", type=int, default=64, help="prior grasps per training scene")
    p.add_argument("--ensemble", type=int, default=3)
    p.add_argument("--epochs", type=int, default=20)
    p.add_argument("--test-scenes", type=int, default=20)
    p.add_argument("--threads", type=int, default=1, help="torch threads (1 is fastest here)")
    p.add_argument("--seed", type=int, default=0)
    return p.parse_args()


def _stage(title: str) -> float:
    print(f"\n== {title}", flush=True)
    return time.perf_counter()


def main() -> None:
    args = _parse()
    torch.set_num_threads(min(2, max(1, args.threads)))
    out = Path(args.out)
    start = time.perf_counter()

    t = _stage(
        f"1. training data: {args.scenes} scenes x {args.grasps} prior grasps "
        f"('train' objects) -> {out / 'data'}"
    )
    data_config = DatasetConfig(
        object_set="train", num_scenes=args.scenes, grasps_per_scene=args.grasps, seed=args.seed
    )
    summary = generate_dataset(out / "data", data_config)
    reasons = ", ".join(f"{k} {v / summary['grasps']:.1%}" for k, v in summary["reasons"].items())
    print(
        f"{summary['scenes']} scenes, {summary['grasps']} grasps; outcomes: {reasons} "
        f"({time.perf_counter() - t:.0f} s)"
    )

    t = _stage(
        f"2. training an ensemble of {args.ensemble} ratio estimators "
        f"(at most {args.epochs} epochs each) -> {out / 'model'}"
    )
    net_config = GraspNetworkConfig()
    options = TrainOptions(ensemble=args.ensemble, epochs=args.epochs, seed=args.seed)
    estimator = train_model(out / "data", out / "model", options, net_config)
    print(f"({time.perf_counter() - t:.0f} s)")

    t = _stage(f"3. planning grasps on {args.test_scenes} unseen scenes ('test' objects)")
    eval_config = EvalConfig(object_set="test", num_scenes=args.test_scenes, seed=1000 + args.seed)
    results = evaluate_model(estimator, net_config, eval_config, out=out / "eval")
    print(format_results(results["summary"]))
    print(f"({time.perf_counter() - t:.0f} s)")

    t = _stage(f"4. pictures of one test scene -> {out}")
    _pictures(estimator, net_config, eval_config, results, out)
    print(f"({time.perf_counter() - t:.0f} s)")

    print(_interpretation(summary, results["summary"]))
    print(f"total time {time.perf_counter() - start:.0f} s")


def _interpretation(data: dict, s: dict) -> str:
    """What the table means, in words that follow the measured numbers."""
    if s["scenes"] == 0:
        return "no test scene could be evaluated"
    n = s["scenes"]
    lines = [
        "",
        "What the numbers mean:",
        f"- The estimator was trained on {data['scenes']} scenes ({data['grasps']} grasps, "
        f"{data['success_rate']:.1%} successful): a laptop-sized budget, orders of magnitude "
        "below the paper's. The paper reports 91% (MAP) and 87.3% (MLE) in simulation.",
        f"- A random prior draw succeeds {s['random']['success_rate']:.1%} of the time on "
        f"these scenes; ranking 1000 prior draws by the learned ratio gives "
        f"{s['best_of_prior']['with_recomputes']:.0%}, and the AUC "
        f"{s['auc_prior_grasps'] or float('nan'):.2f} says how well log r(S=1|h,V) orders "
        "successful above failed grasps on unseen objects.",
        f"- MAP {s['map']['with_recomputes']:.0%} and MLE {s['mle']['with_recomputes']:.0%}: "
        + (
            "the 300 gradient steps improve on the best prior draw."
            if s["map"]["with_recomputes"] > s["best_of_prior"]["with_recomputes"]
            else "the 300 gradient steps do not beat the best prior draw ranked by r. "
            "They climb the "
            "learned log r x prior wherever the estimator is wrong too: trained on this few "
            "scenes, its slope across the object's box is unreliable (benchmarks/grasp_pipeline.py "
            "found the optimised grasps gathering at the box's edges, where the training data "
            "succeed less often). Ranking prior draws uses only the ordering of r, which the "
            "AUC above shows is already informative."
        ),
        f"- Each scene moves a rate by {1 / n:.0%}; {n} scenes give rough numbers only.",
    ]
    return "\n".join(lines)


def _pictures(estimator, net_config, eval_config, results, out: Path) -> None:
    """The MAP grasp of the first evaluated scene (PNG) and that scene's TSDF slices."""
    from simulators.grasping.simulator import GraspSimulator
    from simulators.grasping.vis import plot_tsdf_slices, render_grasp

    if not results["scenes"]:
        print("no scene to draw")
        return
    record = results["scenes"][0]
    with GraspSimulator(eval_config.object_set) as sim:
        scene = sim.sample_scene(record["seed"])
        h = record["map"]["attempts"][-1]["h"]
        outcome = render_grasp(sim, scene, h, out / "map_grasp.png")
    plot_tsdf_slices(
        scene.volume,
        out / "map_grasp_tsdf.png",
        title=f"TSDF V of test scene {scene.seed} ({scene.latent.object_name})",
    )
    print(
        f"{out / 'map_grasp.png'}: MAP grasp on {scene.latent.object_name} -> {outcome.reason}; "
        f"{out / 'map_grasp_tsdf.png'}: its TSDF slices"
    )


if __name__ == "__main__":
    main()
