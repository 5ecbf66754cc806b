"""The evaluation a reviewer believes: every method on >= 200 unseen scenes per object set.

Runs ``evaluate.evaluate_planner`` (the code behind ``sbi-grasp evaluate``) for a model (default:
the shipped one) on the procedural ``test`` split and the two pybullet sets the model never saw,
with MAP, MLE, best-of-prior by r, a random prior draw and the geometric baseline; per cell the
success rate with its 95% Wilson interval (first try and with up to 3 recomputes), the outcome
reasons and the planning time. Writes ``benchmarks/results/grasp_evaluation.{json,md}``, the
reliability plot ``grasp_evaluation_reliability.png`` (also copied to
``docs/img/grasp_reliability.png``). Every scene resumes from ``--out``.

    python benchmarks/grasp_evaluation.py --scenes 200
    python benchmarks/grasp_evaluation.py --model runs/model --scenes 50 --sets test
    python benchmarks/grasp_evaluation.py --arm ur5 --name grasp_evaluation_ur5 --out runs/eval-ur5
"""

# ruff: noqa: E402
import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse
import platform
import shutil
from pathlib import Path

import torch

from simulators.grasping import GraspPlanner
from simulators.grasping.evaluate import EvalConfig, evaluate_planner
from simulators.grasping.planning import PlanConfig
from simulators.grasping.results import write_report

RESULTS = Path(__file__).parent / "results"
DOCS_IMG = Path(__file__).parents[1] / "docs" / "img"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--model", default=None, help="model folder (default: the shipped one)")
    p.add_argument(
        "--sets", nargs="+", default=["test", "pybullet:objects", "pybullet:random_urdfs"]
    )
    p.add_argument("--scenes", type=int, default=200)
    p.add_argument("--calibration-grasps", type=int, default=16)
    p.add_argument("--iters", type=int, default=PlanConfig().num_iter)
    p.add_argument("--score", default="ensemble", choices=("ensemble", "mean", "min"))
    p.add_argument("--start", default=PlanConfig().start, choices=("posterior", "ratio"))
    p.add_argument(
        "--keep", action=argparse.BooleanOptionalAction, default=PlanConfig().keep_best_draw,
        help="PlanConfig.keep_best_draw",
    )  # fmt: skip
    p.add_argument(
        "--smoothing", type=float, nargs=2, default=(0.0, 0.0), metavar=("M", "RAD"),
        help="PlanConfig.smoothing: hand-pose noise the MAP / MLE average over",
    )  # fmt: skip
    p.add_argument("--smoothing-samples", type=int, default=8)
    p.add_argument("--arm", choices=("ur5",), default=None, help="default: the floating hand")
    p.add_argument("--reach-aware", action="store_true", help="EvalConfig.reach_aware (--arm)")
    p.add_argument("--out", default="runs/grasp_evaluation")
    p.add_argument("--name", default="grasp_evaluation")
    args = p.parse_args()
    torch.set_num_threads(1)
    plan = PlanConfig(
        num_iter=args.iters, score=args.score, start=args.start, keep_best_draw=args.keep,
        smoothing=tuple(args.smoothing), smoothing_samples=args.smoothing_samples,
    )  # fmt: skip
    planner = (
        GraspPlanner.pretrained(plan) if args.model is None else GraspPlanner.load(args.model, plan)
    )
    model_id = "pretrained" if args.model is None else str(Path(args.model).resolve())
    results = {}
    for object_set in args.sets:
        config = EvalConfig(object_set=object_set, num_scenes=args.scenes, arm=args.arm,
                            calibration_grasps=args.calibration_grasps, plan=plan,
                            reach_aware=args.reach_aware)  # fmt: skip
        folder = Path(args.out) / object_set.replace(":", "_")
        results[object_set] = evaluate_planner(planner, config, out=folder, model_id=model_id)
    header = (
        f"# Grasp evaluation (benchmarks/grasp_evaluation.py)\n\nModel: {model_id}. Scenes "
        f"scene_seed(1000, j), j < {args.scenes}, per object set; "
        f"{'the UR5 arm' if args.arm == 'ur5' else 'floating hand'}"
        f"{' (planning with its reach)' if args.reach_aware else ''}; plan: "
        f"{plan}. A grasp ending in a failure the planner could foresee (a collision; with the "
        "arm also unreachable, no path or an arm collision) is recomputed from fresh prior draws "
        f"(at most 3 times). CPU ({platform.processor() or platform.machine()}), 1 torch thread, "
        "2 cores shared with other work (planning times are inflated by it)."
    )
    paths = write_report(results, RESULTS, args.name, header)
    DOCS_IMG.mkdir(parents=True, exist_ok=True)
    if args.name == "grasp_evaluation":
        shutil.copyfile(paths["plot"], DOCS_IMG / "grasp_reliability.png")
    print(paths["md"].read_text())


if __name__ == "__main__":
    main()
