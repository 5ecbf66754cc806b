"""A fixed pybullet workload to state trial costs in machine-independent units.

2,000 steps (1/240 s, pybullet's default solver) of 12 ``cube_small.urdf`` boxes dropped in a
3 x 4 grid from 0.1 m onto ``plane.urdf``: they fall, bounce and settle. A trial's cost as a
ratio to this yardstick, both measured in the same run (CPU time of the process), does not
depend on the machine's speed or its load the way milliseconds do.
"""

from __future__ import annotations

import time

import numpy as np
import pybullet as pb
import pybullet_data

__all__ = ["yardstick_seconds"]


def _once() -> float:
    c = pb.connect(pb.DIRECT)
    try:
        pb.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=c)
        pb.setGravity(0, 0, -9.81, physicsClientId=c)
        pb.loadURDF("plane.urdf", physicsClientId=c)
        for i in range(12):
            xy = (0.1 * (i % 3) - 0.1, 0.1 * (i // 3) - 0.15)
            pb.loadURDF("cube_small.urdf", (*xy, 0.1), physicsClientId=c)
        t = time.process_time()
        for _ in range(2000):
            pb.stepSimulation(physicsClientId=c)
        return time.process_time() - t
    finally:
        pb.disconnect(physicsClientId=c)


def yardstick_seconds(repeats: int = 3) -> float:
    """CPU seconds of the yardstick workload (median of ``repeats`` runs)."""
    return float(np.median([_once() for _ in range(repeats)]))


if __name__ == "__main__":
    print(f"yardstick: {yardstick_seconds():.3f} s CPU")
