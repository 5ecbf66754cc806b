"""How the grasp classifier improves with training scenes: held-out loss, AUC and top-1 against N.

For every N of ``--sizes``, a model trained on the dataset's first N scenes (``sbi-grasp train
--scenes N``, the options of the shipped model: up to ``--epochs`` epochs, early stopping after
``--patience``, Adam at ``--lr``) is scored on the same held-out scenes ``[first, first +
scenes)``, which no model saw, with ``heldout_scores.py``'s figures:

- the NRE loss against K = 4 negatives per grasp (ln 2 = 0.6931 is chance, lower is better);
- the within-scene AUC of log r(S = 1 | h, V) (the share of a scene's (success, failure) pairs
  ordered correctly: what ranking draws for planning needs);
- top-1: the realised success of the grasp ranked first of each scene's 64 prior draws.

Each size trains ``--members`` members (seeds 0, 1, ...; member i depends on its seed and the
data alone, so member 0 of a 4-member ensemble is the model of a 1-member run). The row of every
size is its member 0, so the curve compares like with like; the ensemble of a size with several
members gets a row of its own. ``--trained N=FOLDER`` scores a model already trained on the
first N scenes (the shipped one, say) instead of training one. The models go to ``--runs``
(resumed: finished members are loaded, an interrupted one goes on from its last epoch).

Beside the table, the least-squares line of AUC against log10 N over the member-0 rows, and the
N where that line would reach ``--auc-target``: an extrapolation, to plan the data by, not a
measurement.

Writes ``benchmarks/results/<name>.{json,md}``.

    python benchmarks/data_scaling.py --data datasets/parallel_jaw-train --hand parallel_jaw \\
        --sizes 250 500 1000 1500 --first 1500 --scenes 231 \\
        --trained 1500=simulators/grasping/models/parallel_jaw --name data_scaling_parallel_jaw
"""

# ruff: noqa: E402
import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse
import json
import math
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch
from heldout_scores import epochs_cell, heldout_scenes, model_rows, save_results

from simulators.grasping.model.network import GraspNetworkConfig
from simulators.grasping.model.options import TrainOptions
from simulators.grasping.model.training import train_model

RESULTS = Path(__file__).parent / "results"


def parse_trained(items: list[str]) -> dict[int, Path]:
    """``["1500=folder", ...]`` as ``{1500: Path("folder")}``."""
    out = {}
    for item in items:
        n, sep, folder = item.partition("=")
        if not sep or not n.isdigit() or not Path(folder, "train.json").is_file():
            raise SystemExit(f"--trained takes N=FOLDER of a trained model, got {item!r}")
        out[int(n)] = Path(folder)
    return out


def auc_trend(rows: list[dict], target: float) -> dict | None:
    """Least squares AUC = a + b log10 N over ``rows``, and the N where it reaches ``target``."""
    if len({r["scenes"] for r in rows}) < 2:
        return None
    x = np.log10([r["scenes"] for r in rows])
    b, a = np.polyfit(x, [r["auc"] for r in rows], 1)
    reach = 10 ** ((target - a) / b) if b > 0 else math.inf
    return {"intercept": float(a), "per_decade": float(b), "target": target, "scenes": reach}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--data", required=True, help="dataset folder (sbi-grasp generate)")
    p.add_argument("--hand", default="robotiq_3f")
    p.add_argument("--sizes", type=int, nargs="+", required=True, help="training scenes N")
    p.add_argument("--first", type=int, required=True, help="first held-out scene")
    p.add_argument("--scenes", type=int, default=200, help="held-out scenes")
    p.add_argument("--members", type=int, default=1, help="members trained per size")
    p.add_argument("--epochs", type=int, default=60)
    p.add_argument("--patience", type=int, default=8)
    p.add_argument("--lr", type=float, default=3e-3)
    p.add_argument("--trained", nargs="*", default=[], metavar="N=FOLDER")
    p.add_argument("--runs", default="runs/data_scaling", help="folder of the models trained")
    p.add_argument("--auc-target", type=float, default=0.90)
    p.add_argument("--name", default="data_scaling")
    args = p.parse_args()
    if max(args.sizes) > args.first:
        raise SystemExit(f"the held-out scenes start at {args.first}, before N = {max(args.sizes)}")
    trained = parse_trained(args.trained)
    unused = sorted(set(trained) - set(args.sizes))
    if unused:
        raise SystemExit(f"--trained names N = {unused}, which --sizes does not hold")
    torch.set_num_threads(1)
    data, held, negatives = heldout_scenes(args.data, args.first, args.scenes)
    options = TrainOptions(ensemble=args.members, epochs=args.epochs, learning_rate=args.lr,
                           stop_after_epochs=args.patience)  # fmt: skip
    rows = []
    for n in sorted(args.sizes):
        folder = trained.get(n, Path(args.runs) / f"{args.hand}-{n}")
        if n not in trained:
            t = time.process_time()
            train_model(args.data, folder, options, GraspNetworkConfig.for_hand(args.hand),
                        allow_incomplete=True, max_scenes=n, trial=data.config.trial_version,
                        show_progress=False)  # fmt: skip
            print(f"N = {n}: trained in {(time.process_time() - t) / 60:.1f} CPU min", flush=True)
        record = json.loads((folder / "train.json").read_text())
        if record["data_scenes"] != n:
            raise SystemExit(f"{folder} was trained on {record['data_scenes']} scenes, not {n}")
        for row in model_rows(f"N = {n}", folder, held, negatives):
            if row["part"] not in ("member 0", "ensemble") or (
                row["part"] == "ensemble" and len(record["members"]) == 1
            ):
                continue
            first = record["members"][0]
            row.update(scenes=n, folder=str(folder), members=len(record["members"]),
                       epochs=first["epochs"], best_epoch=first["best_epoch"],
                       member_minutes=first["seconds"] / 60)  # fmt: skip
            rows.append(row)
    single = [r for r in rows if r["part"] == "member 0"]
    trend = auc_trend(single, args.auc_target)
    base = float(held.success.mean())
    payload = {"data": args.data, "hand": args.hand, "first": args.first,
               "scenes": len(held), "base_rate": base, "options": vars(args), "rows": rows,
               "auc_trend": trend}  # fmt: skip
    given = (
        "N = " + ", ".join(f"{n:,}" for n in sorted(trained)) + " given by --trained, with the "
        "options of their train.json"
        if trained
        else "none given by --trained"
    )
    lines = [
        "# Held-out scores against training scenes (benchmarks/data_scaling.py)",
        "",
        f"Hand {args.hand}; models trained on the first N scenes of `{args.data}` (here: up "
        f"to {args.epochs} epochs, patience {args.patience}, lr {args.lr:g}; "
        f"{given}), scored on scenes "
        f"{args.first} to {args.first + len(held) - 1}, which none saw ({held.success.shape[1]} "
        f"prior grasps each, base success {base:.1%}). NRE loss against 4 negatives per grasp "
        "(ln 2 = 0.6931 is chance); within-scene AUC of log r(S = 1 | h, V); top-1: the realised "
        "success of the draw ranked first of its scene's 64.",
        "",
        "| N scenes | model | epochs (best), member 0 | minutes, member 0 | NRE loss "
        "| within-scene AUC | top-1 success |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        part = "member 0" if r["part"] == "member 0" else f"ensemble of {r['members']}"
        lines.append(f"| {r['scenes']} | {part} | {epochs_cell(r['epochs'], r['best_epoch'])} | "
                     f"{r['member_minutes']:.1f} | {r['nre_loss']:.4f} | {r['auc']:.3f} | "
                     f"{r['top1_success']:.1%} |")  # fmt: skip
    if trend:
        lines += ["", f"Member 0's AUC = {trend['intercept']:.3f} + {trend['per_decade']:.3f} "
                  f"log10 N (least squares over {len(single)} sizes); at that slope AUC "
                  f"{trend['target']:.2f} lies at N = {trend['scenes']:,.0f} scenes "
                  "(an extrapolation, not a measurement)."]  # fmt: skip
    lines += ["", "Run: `python benchmarks/data_scaling.py " + shlex.join(sys.argv[1:]) + "`"]
    save_results(args.name, payload, lines)


if __name__ == "__main__":
    main()
