"""Toy simulators on manifolds with closed-form posteriors, for tests, tutorials and benchmarks.

- :class:`DirectionTask` (a): a direction on S^2 seen through power-spherical noise.
- :class:`RotationTask` (b): a rotation (unit quaternion) seen through noisy rotated vectors.
- :class:`PoseTask` (c): a pose in R^3 x S^3 seen through noisy marker positions.

Each exposes ``prior``, ``simulator(theta, seed)``, ``log_likelihood``, ``log_posterior``,
``reference_posterior(x, n, seed)`` and ``posterior_mode(x)``.
"""

from simulators.toy.base import ToyTask
from simulators.toy.direction import DirectionTask
from simulators.toy.pose import PoseTask
from simulators.toy.rotation import RotationTask

__all__ = ["ToyTask", "DirectionTask", "RotationTask", "PoseTask", "get_task"]

_TASKS = {"direction": DirectionTask, "rotation": RotationTask, "pose": PoseTask}


def get_task(name: str, **kwargs: object) -> ToyTask:
    """A task by name ("direction", "rotation" or "pose"), with its keyword arguments."""
    if name not in _TASKS:
        raise ValueError(f"name must be one of {sorted(_TASKS)}, got {name!r}")
    return _TASKS[name](**kwargs)
