"""What generating a dataset cost: one record per shard, kept beside the shards.

Every generator run appends a line to its own file ``costs/<start>-<host>-<pid>.jsonl`` in the
dataset folder as each shard is written: the shard, its scene seeds and kept scenes, the CPU and
wall seconds of the process that simulated it, the run's workers, the trial version and the
machine (CPU model, cores). A file per run, so that runs on several machines, each committing
its own shards, never edit the same file. A run killed while writing leaves at most a truncated
last line, which the reader drops and counts; any other line that does not parse is an error
naming its file and line.

The summary is the rate a dataset's owner plans by: scene seeds per CPU-hour (the CPU seconds
of every recorded shard over its seeds), by machine.
"""

from __future__ import annotations

import json
import os
import platform
import socket
import time
from collections import defaultdict
from pathlib import Path
from typing import NamedTuple

__all__ = ["COSTS", "ShardCost", "CostLog", "read_costs", "summarize_costs", "machine"]

#: The folder of a dataset that holds the runs' cost files.
COSTS = "costs"


class ShardCost(NamedTuple):
    """What simulating one shard cost the process that ran it (seconds)."""

    cpu_seconds: float
    wall_seconds: float


def machine() -> str:
    """The CPU model of this machine and its core count, e.g. ``"AMD EPYC x 2"``."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{model} x {os.cpu_count()}"


class CostLog:
    """The cost file of one generator run in the dataset folder ``root`` (module docstring).

    Args:
        root: the dataset folder.
        workers: the run's worker processes (its shards share the machine with each other).
        trial: the trial version of the dataset.
    """

    def __init__(self, root: str | os.PathLike, workers: int, trial: str) -> None:
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        host = "".join(c if c.isalnum() else "-" for c in socket.gethostname())[:40]
        self.path = Path(root) / COSTS / f"{stamp}-{host}-{os.getpid()}.jsonl"
        self.base = {"workers": int(workers), "trial": trial, "machine": machine()}

    def record(self, shard: int, seeds: int, scenes: int, cost: ShardCost) -> None:
        """Append the record of a written shard (``seeds`` scene seeds, ``scenes`` kept)."""
        self.path.parent.mkdir(exist_ok=True)
        line = {"shard": int(shard), "seeds": int(seeds), "scenes": int(scenes),
                "cpu_seconds": round(cost.cpu_seconds, 3),
                "wall_seconds": round(cost.wall_seconds, 3), **self.base}  # fmt: skip
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(json.dumps(line) + "\n")
            f.flush()
            os.fsync(f.fileno())


def read_costs(root: str | os.PathLike) -> tuple[list[dict], int]:
    """Every shard record of the dataset ``root`` and the number of truncated last lines
    dropped (runs killed while writing one).

    Raises:
        ValueError: a line other than a file's last that is not a record (named).
    """
    records, truncated = [], 0
    for path in sorted((Path(root) / COSTS).glob("*.jsonl")):
        text = path.read_text(encoding="utf-8")
        lines = text.split("\n")
        for i, line in enumerate(lines, start=1):
            if not line:
                continue
            try:
                record = json.loads(line)
                if not isinstance(record, dict) or {"shard", "seeds", "cpu_seconds"} - set(record):
                    raise ValueError("not a shard record")
            except ValueError as err:
                if i == len(lines) and not text.endswith("\n"):
                    truncated += 1  # the write a killed run left half done
                    continue
                raise ValueError(f"{path}, line {i}: not a shard's cost record ({err})") from None
            records.append(record)
    return records, truncated


def summarize_costs(root: str | os.PathLike) -> dict:
    """Scene seeds per CPU-hour of the recorded shards of ``root``, in all and by machine:
    ``{"shards", "seeds", "cpu_hours", "seeds_per_cpu_hour", "machines": {name: {...}}}``
    (the latest record of a shard counts once)."""
    records, _ = read_costs(root)
    latest = {r["shard"]: r for r in records}
    by_machine: dict[str, list[dict]] = defaultdict(list)
    for r in latest.values():
        by_machine[f"{r.get('machine', 'unknown')}, {r.get('workers', '?')} workers"].append(r)

    def rate(rs: list[dict]) -> dict:
        seeds = sum(r["seeds"] for r in rs)
        hours = sum(r["cpu_seconds"] for r in rs) / 3600
        return {"shards": len(rs), "seeds": seeds, "cpu_hours": round(hours, 3),
                "seeds_per_cpu_hour": round(seeds / hours, 1) if hours else None}  # fmt: skip

    return {**rate(list(latest.values())),
            "machines": {m: rate(rs) for m, rs in sorted(by_machine.items())}}  # fmt: skip
