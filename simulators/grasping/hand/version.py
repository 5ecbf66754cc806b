"""The identity of a grasp trial: one string that changes whenever anything that decides a
label changes.

A label S of a dataset is a function of (h, z) and of the trial that ran it: the physics
settings, the hand model, the finger controller and the success rule. A dataset, each of its
shards and each model trained on it carry the trial's version, so that labels of two trials are
never mixed in one dataset, a training run is not resumed on another trial's data, and an
evaluation says which trial produced its numbers.

The version is ``"<hand>-<digest>"``: the hand's name and the first 12 hex digits of the SHA-256
of the trial's configuration (every field of ``TrialConfig``, the controller's included, which
holds the success rule's thresholds), of the hand's dimensions (``HandGeometry``, friction
included, which is set at run time) and of its URDF text (links, masses, inertias, joints and
contact parameters). Data written before versions existed is :data:`UNVERSIONED`.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict

from simulators.grasping.hand.model import HandGeometry, hand_urdf
from simulators.grasping.hand.protocol import TrialConfig

__all__ = ["UNVERSIONED", "trial_version"]

#: The trial version of data and models made before trial versions were recorded.
UNVERSIONED = "unversioned"

#: The hand model's name in the version.
HAND_NAME = "robotiq_3f"


def trial_version(trial: TrialConfig | None = None, geometry: HandGeometry | None = None) -> str:
    """The version string of the trial ``trial`` run with the hand ``geometry`` (defaults: the
    simulator's defaults), e.g. ``"robotiq_3f-3f2a9c01d4e5"`` (module docstring)."""
    trial, geometry = trial or TrialConfig(), geometry or HandGeometry()
    payload = json.dumps(
        {"trial": asdict(trial), "hand": asdict(geometry), "urdf": hand_urdf(geometry)},
        sort_keys=True,
    )
    return f"{HAND_NAME}-{hashlib.sha256(payload.encode()).hexdigest()[:12]}"
