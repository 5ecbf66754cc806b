"""The grasp pipeline at a larger size than the demo: how success rates move with training data.

Generates (or reuses) ``--scenes`` training scenes of the "train" objects, trains an ensemble
of ratio estimators on them, and evaluates MAP, MLE, best-of-prior and random grasps on
``--test-scenes`` unseen scenes of the "test" objects, with the paper's plain Riemannian
gradient steps and with Riemannian Adam. Optionally (``--demo-model``) the demo's model is
evaluated on the same scenes, for the effect of the training-set size. Writes
``benchmarks/results/grasp_pipeline.json`` and ``.md``. Every stage resumes from ``--out``.

    python benchmarks/grasp_pipeline.py --scenes 240 --ensemble 2 --epochs 15
"""

# ruff: noqa: E402
import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch/open3d load OpenMP

import argparse
import json
import time
from pathlib import Path

import torch

from simulators.grasping.data.generate import generate_dataset
from simulators.grasping.data.shards import DatasetConfig
from simulators.grasping.evaluate import EvalConfig, evaluate_model
from simulators.grasping.network import GraspNetworkConfig, load_model
from simulators.grasping.training import TrainOptions, train_model

RESULTS = Path(__file__).parent / "results"


def _row(name: str, summary: dict) -> str:
    cells = [
        f"{summary[m]['with_recomputes']:.0%} ({summary[m]['first_attempt']:.0%})"
        for m in ("map", "mle", "best_of_prior")
    ]
    auc = summary.get("auc_prior_grasps")
    return (
        f"| {name} | {' | '.join(cells)} | {summary['random']['success_rate']:.1%} | "
        f"{'n/a' if auc is None else f'{auc:.3f}'} |"
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", default="runs/grasp_pipeline")
    p.add_argument("--scenes", type=int, default=240)
    p.add_argument("--grasps", type=int, default=64)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--ensemble", type=int, default=2)
    p.add_argument("--epochs", type=int, default=15)
    p.add_argument("--test-scenes", type=int, default=20)
    p.add_argument("--demo-model", default=None, help="also evaluate this model folder")
    args = p.parse_args()
    torch.set_num_threads(1)
    out = Path(args.out)
    timings = {}

    t = time.perf_counter()
    data = generate_dataset(
        out / "data",
        DatasetConfig(num_scenes=args.scenes, grasps_per_scene=args.grasps, seed=args.seed),
    )
    timings["generate_s"] = time.perf_counter() - t
    t = time.perf_counter()
    net_config = GraspNetworkConfig()
    estimator = train_model(
        out / "data",
        out / "model",
        TrainOptions(ensemble=args.ensemble, epochs=args.epochs, seed=args.seed),
        net_config,
    )
    timings["train_s"] = time.perf_counter() - t

    models = {f"{data['scenes']} scenes": (estimator, net_config, "model")}
    if args.demo_model:
        demo, demo_config = load_model(args.demo_model)
        models["demo model"] = (demo, demo_config, "demo")
    runs = {}
    for label, (est, config, tag) in models.items():
        for optimizer in ("sgd", "adam"):
            t = time.perf_counter()
            ev = EvalConfig(num_scenes=args.test_scenes, seed=1000, optimizer=optimizer)
            res = evaluate_model(est, config, ev, out=out / f"eval_{tag}_{optimizer}")
            runs[f"{label}, {optimizer}"] = res["summary"]
            timings[f"evaluate_{tag}_{optimizer}_s"] = time.perf_counter() - t

    payload = {
        "data": {k: v for k, v in data.items() if k != "skipped_seeds"},
        "ensemble": args.ensemble,
        "epochs": args.epochs,
        "history": [
            {
                "epochs": h.epochs,
                "best_validation_loss": h.best_validation_loss,
                "seconds": h.seconds,
            }
            for h in estimator.history
        ],
        "runs": runs,
        "timings": timings,
    }
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "grasp_pipeline.json").write_text(json.dumps(payload, indent=2))
    lines = [
        "# Grasp pipeline (benchmarks/grasp_pipeline.py)",
        "",
        f"Training: {data['scenes']} scenes x {args.grasps} prior grasps of the 'train' objects "
        f"({data['success_rate']:.1%} successful), each also turned by 90/180/270 degrees; "
        f"ensemble of {args.ensemble}, at most {args.epochs} epochs. Test: "
        f"{args.test_scenes} scenes of the unseen 'test' objects (scene seeds "
        "data.scene_seed(1000, j)), the same for every row. MAP/MLE: "
        "1000 prior draws, the best kept, 300 steps of 0.008 (position) / 0.005 "
        "(orientation), position kept in the prior's box; sgd = the paper's plain Riemannian "
        "gradient steps, adam = Riemannian Adam. A grasp in collision at its pre-grasp pose is "
        "recomputed up to 3 times. CPU, 1 thread, 2 shared cores.",
        "",
        "| model, optimiser | MAP (1st try) | MLE (1st try) | best of 1000 prior by r "
        "(1st try) | random prior draw | AUC of log r on prior grasps |",
        "|---|---|---|---|---|---|",
        *[_row(name, s) for name, s in runs.items()],
        "",
        "Timings (s; a stage read back from --out costs about 0): "
        + ", ".join(f"{k} {v:.0f}" for k, v in timings.items()),
        "",
    ]
    (RESULTS / "grasp_pipeline.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
