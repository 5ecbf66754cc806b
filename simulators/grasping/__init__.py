"""The grasping forward model: a floating Robotiq 3-finger hand, a randomised table scene,
depth images fused into a TSDF, the grasp prior p(h | V), and fast grasp trials.

``GraspSimulator`` is the entry point; see ``simulator.py``.
"""

from simulators.grasping.hand import APPROACH_AXIS, top_down_quaternion
from simulators.grasping.simulator import GraspSimulator, Scene, SimulatorConfig, check_grasps
from simulators.grasping.trial import REASONS, Outcome, TrialConfig

__all__ = [
    "GraspSimulator",
    "Scene",
    "SimulatorConfig",
    "Outcome",
    "TrialConfig",
    "REASONS",
    "APPROACH_AXIS",
    "top_down_quaternion",
    "check_grasps",
]
