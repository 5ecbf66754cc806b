"""The argument types of ``sbi-grasp`` (:mod:`simulators.grasping.cli`): values checked as
they are parsed, with a message that says what is allowed."""

from __future__ import annotations

__all__ = ["shard_range"]


def shard_range(text: str | None) -> range | None:
    """``"START:STOP"`` as a range of shard indices (None: all)."""
    if text is None:
        return None
    start, sep, stop = text.partition(":")
    if not sep or not start.isdigit() or not stop.isdigit() or int(stop) <= int(start):
        raise ValueError(f"--shards must be START:STOP with 0 <= START < STOP, got {text!r}")
    return range(int(start), int(stop))
