"""Does another architecture or training rank held-out grasps better? Member 0 of each, paired.

Each variant is the hand's default ``GraspNetworkConfig`` and the benchmark's ``TrainOptions``
with some fields of either changed (``--variant wide hidden_features=512``, ``--variant smooth
position_noise=0.002``). Member 0 of each (seed 0 unless the variant changes it, so the same
validation split and the same draws of training as member 0 of any ensemble of the same
options) is trained on the dataset's first ``--train-scenes`` scenes (up to ``--epochs`` epochs,
early stopping after ``--patience``, Adam at ``--lr``, otherwise ``TrainOptions``' defaults,
which are ``sbi-grasp train``'s), and scored on the held-out scenes ``[first, first + scenes)``
with ``heldout_scores.py``'s figures: the NRE loss against K = 4 negatives per grasp, the
within-scene AUC of log r(S = 1 | h, V) and the top-1 success among each scene's 64 prior draws.

Every variant is paired with the default on the same scenes: the AUC difference with a 95%
bootstrap interval over scenes, and the scenes each orders better. The interval holds the
scenes' spread, not the training's: a variant that changes only ``seed`` measures how far two
members of the same options land apart, the yardstick for the others.

``--trained NAME=FOLDER`` scores member 0 of a model already trained (``default=runs/model``,
say) instead of training it; its ``train.json`` must record the same network, options (the
ensemble size aside) and scenes. Trained variants go to ``--runs`` (resumed: a finished member
is loaded, an interrupted one goes on from its last epoch). Writes
``benchmarks/results/<name>.{json,md}``.

    python benchmarks/network_variants.py --data datasets/robotiq_3f-train --train-scenes 3000 \\
        --first 3000 --scenes 150 --epochs 120 --patience 20 \\
        --variant wide hidden_features=512 --trained default=runs/robotiq-3000
"""

# ruff: noqa: E402
import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse
import json
import shlex
import sys
import time
from dataclasses import asdict, fields, replace
from pathlib import Path

import torch
from heldout_scores import (
    epochs_cell,
    heldout_scenes,
    paired_auc_difference,
    save_results,
    score_row,
)

from sbi_manifold.inference import EnsembleRatioEstimator
from simulators.grasping.model.files import load_model
from simulators.grasping.model.network import GraspNetworkConfig
from simulators.grasping.model.options import TrainOptions
from simulators.grasping.model.training import recorded_run, train_model

DEFAULT = "default"


def parse_variant(
    hand: str, name: str, changes: list[str], options: TrainOptions
) -> tuple[GraspNetworkConfig, TrainOptions]:
    """The hand's default network and ``options`` with ``changes`` (``["key=value", ...]``,
    values as JSON; a key names a field of either, the ensemble size and the hand aside)."""
    values = GraspNetworkConfig.for_hand(hand).to_dict()
    network_keys = {f.name for f in fields(GraspNetworkConfig)} - {"hand"}
    option_keys = {f.name for f in fields(TrainOptions)} - {"ensemble"}
    trained: dict = {}
    for change in changes:
        key, sep, text = change.partition("=")
        if not sep or key not in network_keys | option_keys:
            raise SystemExit(
                f"variant {name!r}: {change!r} is not KEY=VALUE with KEY one of "
                f"{sorted(network_keys | option_keys)}"
            )
        try:
            value = json.loads(text)
        except json.JSONDecodeError as err:
            raise SystemExit(f"variant {name!r}: {text!r} is not a JSON value ({err})") from None
        (values if key in network_keys else trained)[key] = value
    try:
        return GraspNetworkConfig.from_dict(values), replace(options, **trained)
    except (TypeError, ValueError) as err:
        raise SystemExit(f"variant {name!r}: {err}") from None


def check_trained(folder: Path, config: GraspNetworkConfig, options: TrainOptions, n: int) -> None:
    """Refuse a ``--trained`` folder that records another network, other options or scenes."""
    try:
        record = recorded_run(json.loads((folder / "train.json").read_text()))
    except ValueError as err:  # a broken train.json, or options of another version
        raise SystemExit(f"{folder}/train.json: {err}") from None
    if GraspNetworkConfig.from_dict(record["network"]) != config:
        raise SystemExit(f"{folder} was trained with another network than its variant's")
    wanted = {k: v for k, v in asdict(options).items() if k != "ensemble"}
    held = {k: record["options"][k] for k in wanted}
    if held != wanted:
        differ = sorted(k for k in wanted if held[k] != wanted[k])
        raise SystemExit(f"{folder} was trained with other options: {differ}")
    if record["data_scenes"] != n:
        raise SystemExit(f"{folder} was trained on {record['data_scenes']} scenes, not {n}")


def parse_trained(items: list[str], variants: dict) -> dict[str, Path]:
    """``["NAME=FOLDER", ...]`` as ``{NAME: Path(FOLDER)}``: each NAME a variant, each FOLDER a
    trained model (with its ``train.json``)."""
    out = {}
    for item in items:
        name, sep, folder = item.partition("=")
        if not sep or name not in variants or not Path(folder, "train.json").is_file():
            raise SystemExit(
                f"--trained takes NAME=FOLDER with NAME one of {sorted(variants)} and FOLDER a "
                f"trained model, got {item!r}"
            )
        out[name] = Path(folder)
    return out


def member_zero(folder: Path):
    """Member 0 of the model in ``folder`` and its ``train.json`` record."""
    estimator, _ = load_model(folder)
    if isinstance(estimator, EnsembleRatioEstimator):
        estimator = estimator.estimators[0]
    record = json.loads((folder / "train.json").read_text())["members"][0]
    return estimator, record


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--data", required=True, help="dataset folder (sbi-grasp generate)")
    p.add_argument("--hand", default="robotiq_3f")
    p.add_argument("--train-scenes", type=int, required=True, help="training scenes N")
    p.add_argument("--first", type=int, required=True, help="first held-out scene")
    p.add_argument("--scenes", type=int, default=200, help="held-out scenes")
    p.add_argument("--variant", nargs="+", action="append", default=[],
                   metavar="NAME KEY=VALUE", help="a variant: its name, its changes")  # fmt: skip
    p.add_argument("--epochs", type=int, default=120)
    p.add_argument("--patience", type=int, default=20)
    p.add_argument("--lr", type=float, default=3e-3)
    p.add_argument("--trained", nargs="*", default=[], metavar="NAME=FOLDER")
    p.add_argument("--runs", default="runs/network_variants", help="folder of the models trained")
    p.add_argument("--name", default="network_variants")
    args = p.parse_args()
    if args.train_scenes > args.first:
        raise SystemExit(
            f"the held-out scenes start at {args.first}, before N = {args.train_scenes}"
        )
    base_options = TrainOptions(ensemble=1, epochs=args.epochs, learning_rate=args.lr,
                                stop_after_epochs=args.patience)  # fmt: skip
    variants = {DEFAULT: parse_variant(args.hand, DEFAULT, [], base_options)}
    for name, *changes in args.variant:
        if name in variants or not changes:
            raise SystemExit(f"variant {name!r}: a new name and at least one change are needed")
        variants[name] = parse_variant(args.hand, name, changes, base_options)
    trained = parse_trained(args.trained, variants)
    default = variants[DEFAULT][0].to_dict() | asdict(base_options)
    torch.set_num_threads(1)
    data, held, negatives = heldout_scenes(args.data, args.first, args.scenes)
    rows, scores = [], {}
    for name, (config, options) in variants.items():
        if name in trained:
            folder = trained[name]
            check_trained(folder, config, options, args.train_scenes)
        else:
            folder = Path(args.runs) / f"{args.hand}-{args.train_scenes}-{name}"
            t = time.process_time()
            train_model(args.data, folder, options, config, allow_incomplete=True,
                        max_scenes=args.train_scenes, trial=data.config.trial_version,
                        show_progress=False)  # fmt: skip
            print(f"{name}: trained in {(time.process_time() - t) / 60:.1f} CPU min", flush=True)
        estimator, record = member_zero(folder)
        row, scores[name] = score_row(name, "member 0", estimator, held, negatives)
        chosen = config.to_dict() | asdict(options)
        changed = {k: v for k, v in chosen.items() if v != default[k]}
        row.update(folder=str(folder), changes=changed, epochs=record["epochs"],
                   best_epoch=record["best_epoch"], member_minutes=record["seconds"] / 60,
                   validation_loss=record["best_validation_loss"],
                   parameters=sum(w.numel() for w in estimator.parameters()))  # fmt: skip
        if name != DEFAULT:
            row["paired_auc"] = paired_auc_difference(scores[DEFAULT], scores[name], held.success)
        rows.append(row)
    base = float(held.success.mean())
    payload = {"data": args.data, "hand": args.hand, "train_scenes": args.train_scenes,
               "first": args.first, "scenes": len(held), "base_rate": base,
               "options": asdict(base_options), "rows": rows}  # fmt: skip
    lines = [
        "# Network and training variants on held-out scenes (benchmarks/network_variants.py)",
        "",
        f"Hand {args.hand}; member 0 of each variant trained on the first {args.train_scenes:,} "
        f"scenes of `{args.data}` (up to {args.epochs} epochs, patience {args.patience}, lr "
        f"{args.lr:g}), scored on scenes {args.first} to {args.first + len(held) - 1}, which "
        f"none saw ({held.success.shape[1]} prior grasps each, base success {base:.1%}). NRE "
        "loss against 4 negatives per grasp (ln 2 = 0.6931 is chance); within-scene AUC of "
        "log r(S = 1 | h, V); top-1: the realised success of the draw ranked first of its "
        "scene's 64; the validation loss is the member's on its own validation scenes at the "
        "epoch kept (chosen on them by early stopping, so biased low). The AUC difference is "
        "paired with the default on the same scenes (95% "
        "interval from 2000 bootstrap resamples of the scenes; scenes ordered better / worse).",
        "",
        "| variant | changes | parameters | epochs (best) | wall minutes | validation loss "
        "| NRE loss | within-scene AUC | AUC against the default | top-1 success |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        changes = ", ".join(f"{k} = {v}" for k, v in r["changes"].items()) or "none"
        c = r.get("paired_auc")
        paired = (
            f"{c['difference']:+.3f} ({c['ci'][0]:+.3f} to {c['ci'][1]:+.3f}; "
            f"{c['scenes_better']} / {c['scenes_worse']})"
            if c
            else "-"
        )
        lines.append(f"| {r['model']} | {changes} | {r['parameters']:,} | "
                     f"{epochs_cell(r['epochs'], r['best_epoch'])} | {r['member_minutes']:.1f} | "
                     f"{r['validation_loss']:.4f} | {r['nre_loss']:.4f} | "
                     f"{r['auc']:.3f} | {paired} | {r['top1_success']:.1%} |")  # fmt: skip
    lines += ["", "Run: `python benchmarks/network_variants.py " + shlex.join(sys.argv[1:]) + "`"]
    save_results(args.name, payload, lines)


if __name__ == "__main__":
    main()
