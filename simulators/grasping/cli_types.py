"""The argument types of ``sbi-grasp`` (:mod:`simulators.grasping.cli`): values checked as
they are parsed, with a message that says what is allowed."""

from __future__ import annotations

__all__ = ["hand_view", "shard_range"]


def shard_range(text: str | None) -> range | None:
    """``"START:STOP"`` as a range of shard indices (None: all)."""
    if text is None:
        return None
    start, sep, stop = text.partition(":")
    if not sep or not start.isdigit() or not stop.isdigit() or int(stop) <= int(start):
        raise ValueError(f"--shards must be START:STOP with 0 <= START < STOP, got {text!r}")
    return range(int(start), int(stop))


def hand_view(points: list[int] | None) -> dict:
    """``--hand-view``'s point counts as ``GraspNetworkConfig`` fields: ``{}`` if none were given
    (the hand's lattice), ``{"hand_view": None}`` for ``0`` (no hand view), else
    ``{"hand_view": (nx, ny, nz)}``."""
    if points is None:
        return {}
    if points == [0]:
        return {"hand_view": None}
    if len(points) != 3 or min(points) < 1:
        raise ValueError(f"--hand-view takes three point counts >= 1 (or 0 for none), got {points}")
    return {"hand_view": tuple(points)}
