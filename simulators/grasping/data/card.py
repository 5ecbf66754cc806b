"""The dataset card written beside a dataset's shards (``DATASET.md``): what it holds, which
trial labelled it, and the command that extends it."""

from __future__ import annotations

import os
from pathlib import Path

from simulators.grasping.data.provenance import describe_codes
from simulators.grasping.data.shards import write_bytes_atomic
from simulators.grasping.hand.hands import DEFAULT_HAND
from simulators.grasping.hand.version import UNVERSIONED, hand_of_version

__all__ = ["dataset_card", "describe_cost", "write_dataset_card"]


def generate_command(root: str | os.PathLike, config: dict) -> str:
    """The ``sbi-grasp generate`` command that makes (or extends, with a larger ``--scenes``)
    the dataset ``root`` of ``config`` (a ``DatasetConfig`` as a dict)."""
    parts = [
        f"sbi-grasp generate --out {root}",
        f"--object-set {config['object_set']}",
        f"--scenes {config['num_scenes']}",
        f"--grasps {config['grasps_per_scene']}",
        f"--shard-size {config['scenes_per_shard']}",
        f"--seed {config['seed']}",
    ]
    if config.get("object_scale", 1.0) != 1.0:
        parts.append(f"--object-scale {config['object_scale']}")
    if config.get("fit_objects"):
        parts.append("--fit-objects")
    hand = hand_of_version(config.get("trial_version", UNVERSIONED))
    if hand not in (None, DEFAULT_HAND):
        parts.append(f"--hand {hand}")  # the trial's hand labels the shards that extend it
    return " ".join(parts)


def describe_cost(cost: dict | None) -> str:
    """The card's line on what the recorded shards cost (``costs.summarize_costs``)."""
    if not cost or not cost.get("shards"):
        return "not recorded (the shards predate the cost records of `costs/`)"
    machines = "; ".join(
        f"{name}: {m['seeds_per_cpu_hour']} over {m['shards']} shards"
        for name, m in cost["machines"].items()
    )
    return (
        f"{cost['seeds_per_cpu_hour']} scene seeds per CPU-hour over the {cost['shards']} shards "
        f"with a record in `costs/` ({cost['cpu_hours']:.1f} CPU-hours; by machine: {machines})"
    )


def dataset_card(root: str | os.PathLike, summary: dict) -> str:
    """``DATASET.md`` of a dataset from its summary (``generate.summarize_dataset``)."""
    config = summary["config"]
    grasps = max(summary["grasps"], 1)
    mix = ", ".join(f"{r} {n / grasps:.1%}" for r, n in summary["reasons"].items() if n)
    env = summary.get("environment") or {}
    done = "complete" if summary["complete"] else "being generated"
    total = -(-config["num_scenes"] // config["scenes_per_shard"])
    return "\n".join([
        f"# Dataset `{Path(root).name}`",
        "",
        f"Grasp trials of the `{config['object_set']}` objects, labelled by trial "
        f"`{config['trial_version']}`: {summary['scenes']} scenes x "
        f"{config['grasps_per_scene']} prior grasps = {summary['grasps']} trials "
        f"({summary['shards']} of {total} shards, {done}; "
        f"{len(summary['skipped_seeds'])} scene seeds skipped: no object in V or no feasible "
        "grasp).",
        "",
        f"- outcome mix: {mix or 'none yet'}",
        f"- success rate: {summary['success_rate']:.2%}",
        f"- labelled by code: {describe_codes(summary.get('codes', {}))} "
        "(`provenance.code_version`: the commit of the labelling code)",
        f"- cost: {describe_cost(summary.get('cost'))}",
        f"- config: {config}",
        f"- started on: {', '.join(f'{k} {v}' for k, v in env.items())}",
        "",
        "The label shards (`shard-*.npz`) are the data; the volumes V are rebuilt from the scene "
        "seeds into `volumes/` (not kept in the repository) when the dataset is read, and "
        "checked against the digests the shards hold.",
        "",
        "Extend it (the same command with more `--scenes` goes on from the last shard):",
        "",
        "```sh",
        generate_command(root, config),
        "```",
        "",
    ])  # fmt: skip


def write_dataset_card(root: str | os.PathLike, summary: dict) -> Path:
    """Write ``DATASET.md`` into the dataset folder ``root``."""
    path = Path(root) / "DATASET.md"
    write_bytes_atomic(path, dataset_card(root, summary).encode())
    return path
