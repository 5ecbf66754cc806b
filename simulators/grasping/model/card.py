"""The model card written beside a trained ensemble (``sbi-grasp card``): ``MODEL.md``.

It records what a user needs to trust (or distrust) the weights: the data (scenes, grasps,
outcome mix), the command and seeds, training time and hardware, each member's validation loss,
and the evaluation table (``sbi-grasp evaluate``'s report), all read from the files the
commands wrote: ``train.json`` in the model folder and the evaluation's JSON report.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from pathlib import Path

from simulators.grasping.data.provenance import describe_codes
from simulators.grasping.data.shards import read_json
from simulators.grasping.hand.hands import DEFAULT_HAND
from simulators.grasping.hand.version import UNVERSIONED
from simulators.grasping.model.files import model_calibration, pretrained_model_path
from simulators.grasping.model.network import GraspNetworkConfig
from simulators.grasping.results import format_results

__all__ = ["model_card", "write_model_card", "ship_model", "SHIPPED_FILES", "MAX_SHIPPED_BYTES"]

#: What the package ships of a trained model folder: the ensemble's weights and architecture,
#: the training record and the card (not the members' checkpoints with Adam's state).
SHIPPED_FILES = ("model.pt", "model.json", "train.json", "MODEL.md")
MAX_SHIPPED_BYTES = 20 * 2**20

#: One evaluation report JSON, several, or none.
EvaluationFiles = str | os.PathLike | Sequence[str | os.PathLike] | None


def model_card(model: str | os.PathLike, evaluation: EvaluationFiles = None,
               command: str = "", notes: str = "") -> str:  # fmt: skip
    """The card's markdown for the model folder ``model`` (and evaluation report JSONs: one
    path or several, e.g. the floating hand's and the arm's).

    Raises:
        FileNotFoundError: ``model`` has no ``train.json`` (not written by ``sbi-grasp train``),
            or an evaluation report is missing.
        ValueError: ``train.json`` or a report is not valid JSON, or a report is not one
            written by ``sbi-grasp evaluate`` (the message names the file).
    """
    model = Path(model)
    record_file = model / "train.json"
    if not record_file.is_file():
        raise FileNotFoundError(f"{str(model)!r} has no train.json: train it with sbi-grasp train")
    run = read_json(record_file)
    opts, members = run["options"], run.get("members", [])
    reasons = run.get("data_reasons", {})
    grasps = run.get("data_grasps", 0)
    mix = ", ".join(f"{k} {v} ({v / grasps:.1%})" for k, v in reasons.items() if grasps)
    hw = run.get("hardware", {})
    total = sum(m.get("seconds", 0.0) for m in members)
    network = GraspNetworkConfig.from_dict(run["network"]) if "network" in run else None
    view = None if network is None else network.hand_view
    view_text = (
        f", and the TSDF read at {' x '.join(map(str, view))} points in the grasp frame "
        "(`simulators.grasping.model.hand_view`)"
        if view
        else ""
    )
    head_text = (
        "S an input of the hidden layers and selecting one of two logits"
        if network is None or network.outcome_input  # (older models: network.py)
        else "S selecting one of two logits of hidden layers on (h, V) alone"
    )
    hand = DEFAULT_HAND if network is None else network.hand
    codes = (
        describe_codes(run["data_codes"])
        if run.get("data_codes")
        else "not recorded (trained before the shards' code versions were kept)"
    )
    lines = [
        "# Grasp model card",
        "",
        f"Hand: `{hand}` (`simulators.grasping.hand.hands`).",
        "",
        "Ratio-estimator ensemble log r(S | h, V) of the paper's d_phi (3D CNN on the 40^3 TSDF,"
        f" 2 x 256 head{view_text}; {head_text}), trained by NRE with negatives from the same "
        "scene's trials.",
        "",
        "## Data",
        "",
        f"- dataset: {run['data'].get('object_set')} objects, {run.get('data_scenes')} scenes x "
        f"{run['data'].get('grasps_per_scene')} prior grasps = {grasps} trials "
        f"(dataset config: {json.dumps(run['data'])})",
        f"- trial version: {run['data'].get('trial_version', UNVERSIONED)} (the physics, hand "
        "and success rule that labelled the grasps)",
        f"- labelled by code: {codes} (the commit of the labelling code, stamped in each shard)",
        f"- outcome mix: {mix}",
        f"- success rate: {run.get('data_success_rate', float('nan')):.2%}",
        "",
        "## Training",
        "",
        f"- command: `{command or 'sbi-grasp train ...'}`",
        f"- options: {json.dumps(opts)}",
        f"- seeds: members {[m.get('seed') for m in members]} (member i: seed {opts['seed']} + i;"
        " the same seed splits its validation scenes)",
        f"- hardware: {hw.get('device')} ({hw.get('name')}), {hw.get('torch_threads')} torch "
        f"thread(s), {hw.get('cpu_count')} CPUs, torch {hw.get('torch')}",
        f"- training time: {total / 60:.1f} min in all",
        "",
        "| member | seed | epochs | best epoch | validation loss (ln 2 = 0.6931 is chance) | "
        "validation within-scene AUC | train / validation scenes | minutes |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for i, m in enumerate(members):
        auc = m.get("best_validation_auc", math.nan)  # not recorded before the field existed
        lines.append(
            f"| {i} | {m['seed']} | {m['epochs']} | {m['best_epoch'] + 1} | "
            f"{m['best_validation_loss']:.4f} | {'-' if math.isnan(auc) else f'{auc:.3f}'} | "
            f"{m['num_train']} / {m['num_validation']} | {m['seconds'] / 60:.1f} |"
        )
    calibration = model_calibration(model) if (model / "model.json").is_file() else None
    lines += ["", "## Calibration of the predicted success", ""]
    lines.append(
        "Not calibrated: the predicted success of planned grasps is the classifier's, "
        "optimistic by the winner's curse (`sbi-grasp calibrate`)."
        if calibration is None
        else f"p = {calibration.formula} of the "
        f"uncalibrated logit l, fitted on {calibration.grasps} {calibration.method} grasps "
        f"of {calibration.scenes} {calibration.object_set} scenes, trial "
        f"{calibration.trial_version} (`sbi-grasp calibrate`). It applies to the grasps the "
        "planner returns (MAP, MLE, best of prior); a prior draw's predicted success is the "
        "classifier's own, sigmoid(l)."
    )
    lines += ["", "## Evaluation", ""]
    if evaluation is None:
        lines += ["Not evaluated yet: run `sbi-grasp evaluate` and write the card again.", ""]
    else:
        reports = [evaluation] if isinstance(evaluation, (str, os.PathLike)) else evaluation
        for path in reports:
            for key, part in read_json(path).items():
                if not (isinstance(part, dict) and isinstance(part.get("config"), dict)
                        and isinstance(part.get("summary"), dict)):  # fmt: skip
                    raise ValueError(
                        f"{str(path)!r} is not a report written by sbi-grasp evaluate "
                        f"(grasp_evaluation.json): its entry {key!r} has no config and summary"
                    )
                cfg = part["config"]
                hand = "the UR5 arm" if cfg.get("arm") == "ur5" else "floating hand"
                hand += ", planning with its reach" if cfg.get("reach_aware") else ""
                lines.append(format_results(
                    {"max_recomputes": cfg.get("max_recomputes"), **part["summary"]},
                    f"### {key}, {hand} (scenes from seed {cfg['seed']}, plan: "
                    f"{json.dumps(cfg['plan'])})\n",
                ))  # fmt: skip
                lines.append("")
    if notes:
        lines += ["## Notes", "", notes]
    return "\n".join(lines) + "\n"


def write_model_card(model: str | os.PathLike, evaluation: EvaluationFiles = None,
                     command: str = "", notes: str = "") -> Path:  # fmt: skip
    """Write ``MODEL.md`` into the model folder and return its path."""
    path = Path(model) / "MODEL.md"
    path.write_text(model_card(model, evaluation, command, notes))
    return path


def ship_model(model: str | os.PathLike, dest: str | os.PathLike | None = None) -> Path:
    """Copy a trained model's :data:`SHIPPED_FILES` into the package's model folder of its
    hand (``GraspPlanner.pretrained(hand=...)`` loads it; ``models/grasp`` for the Robotiq 3F).

    Raises:
        FileNotFoundError: a file is missing (write the card first); ValueError: more than
            :data:`MAX_SHIPPED_BYTES` in all.
    """
    import shutil

    model = Path(model)
    missing = [f for f in SHIPPED_FILES if not (model / f).is_file()]
    if missing:
        raise FileNotFoundError(f"{str(model)!r} lacks {missing} (train, then write the card)")
    size = sum((model / f).stat().st_size for f in SHIPPED_FILES)
    if size > MAX_SHIPPED_BYTES:
        raise ValueError(f"the model takes {size / 2**20:.1f} MB, more than the 20 MB shipped")
    if dest is None:
        hand = json.loads((model / "model.json").read_text())["config"].get("hand", DEFAULT_HAND)
        dest = pretrained_model_path(hand)
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    for f in SHIPPED_FILES:
        shutil.copyfile(model / f, dest / f)
    return dest
