"""The grasping forward model: a floating hand (the Robotiq 3F or a parallel jaw, behind one
interface, ``hand.base.Hand``), a randomised table scene, depth images fused into a TSDF, the
grasp prior p(h | V), and fast grasp trials.

``GraspSimulator`` is the entry point; see ``simulator.py``. The package reads by stage:
``world/`` (what is on the table), ``hand/`` (the hand and one trial), ``robot/`` (the UR5
cell), ``perception/`` (what the robot sees), ``prior/`` (p(h | V)), ``model/`` (the ratio
network and its training), ``data/`` (simulate, store, load), then ``planning``, ``evaluate``,
``results`` and ``cli`` on top.

Importing the package loads the simulator alone; ``GraspPlanner`` (the network, planning and
their dependencies) is imported the first time it is asked for.
"""

import os

# Open3D's OpenMP threads spin-wait between frames and burn a whole core otherwise (TSDF fusion
# measured 46 ms CPU per scene instead of 15 ms). It must be set before torch or Open3D start their
# OpenMP runtime; a value the user set is kept.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from simulators.grasping.hand.frames import APPROACH_AXIS, top_down_quaternion
from simulators.grasping.hand.trial import REASONS, Outcome, TrialConfig
from simulators.grasping.simulator import GraspSimulator, Scene, SimulatorConfig, check_grasps

__all__ = [
    "GraspSimulator",
    "GraspPlanner",
    "Scene",
    "SimulatorConfig",
    "Outcome",
    "TrialConfig",
    "REASONS",
    "APPROACH_AXIS",
    "top_down_quaternion",
    "check_grasps",
]


def __getattr__(name: str):
    # The planner pulls in the network and the MAP: load it only when it is used.
    if name == "GraspPlanner":
        from simulators.grasping.planning import GraspPlanner

        return GraspPlanner
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
