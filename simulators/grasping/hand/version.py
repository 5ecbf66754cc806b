"""The identity of a grasp trial where data and models record it.

A label S of a dataset is a function of (h, z) and of the trial that ran it: the physics
settings, the hand model, the finger controller and the success rule.
:func:`~simulators.grasping.hand.protocol.trial_version` names that trial in one string that
changes whenever any of them does; a dataset, each of its shards and each model trained on it
carry it, so that labels of two trials are never mixed in one dataset, a training run is not
resumed on another trial's data, and an evaluation says which trial produced its numbers. Data
written before versions existed is :data:`UNVERSIONED`.
"""

from __future__ import annotations

from simulators.grasping.hand.protocol import trial_version

__all__ = ["UNVERSIONED", "trial_version"]

#: The trial version of data and models made before trial versions were recorded.
UNVERSIONED = "unversioned"
