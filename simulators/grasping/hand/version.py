"""The identity of a grasp trial where data and models record it.

A label S of a dataset is a function of (h, z) and of the trial that ran it: the hand (its
model, its controller), the physics settings and the success rule. :func:`trial_version`
names that trial in one string that changes whenever any of them does; a dataset, each of its
shards and each model trained on it carry it, so that labels of two trials are never mixed in
one dataset, a training run is not resumed on another trial's data, and an evaluation says
which trial produced its numbers. The string starts with the hand's name
(:func:`hand_of_version`). Data written before versions existed is :data:`UNVERSIONED`.
"""

from __future__ import annotations

import hashlib
import json

from simulators.grasping.hand.base import Hand
from simulators.grasping.hand.hands import as_hand
from simulators.grasping.hand.protocol import TrialConfig

__all__ = ["UNVERSIONED", "hand_of_version", "trial_version"]

#: The trial version of data and models made before trial versions were recorded.
UNVERSIONED = "unversioned"


def trial_version(config: TrialConfig | None = None, hand: Hand | str | None = None) -> str:
    """The identity of the trial that labels grasps: "<hand>/<protocol>-<digest>".

    The digest is the first 8 hex digits of the SHA-256 of the JSON (keys sorted) of
    ``{"trial": hand.trial_settings(config), **hand.digest_content()}``: the trial's fields
    that the hand's labels depend on (the physics settings, the controller, the timing and the
    success rule), the hand's dimensions (friction included, which is set at run time) and its
    URDF (links, masses, inertias, joints). Two trials with the same version give the same
    labels; any change of a field changes it. For the Robotiq 3F: "robotiq_3f/2-cd65e292" for
    the trial of its committed datasets.

    Args:
        config: the trial (default: the hand's, ``Hand.default_trial``).
        hand: the hand, or its name (``hands.as_hand``; default the Robotiq 3F).
    """
    hand = as_hand(hand)
    config = config or hand.default_trial()
    settings = json.dumps(
        {"trial": hand.trial_settings(config), **hand.digest_content()},
        sort_keys=True,
        default=repr,
    )
    digest = hashlib.sha256(settings.encode()).hexdigest()[:8]
    return f"{hand.name}/{hand.protocol}-{digest}"


def hand_of_version(version: str) -> str | None:
    """The hand's name a trial version starts with (None for :data:`UNVERSIONED`)."""
    if version == UNVERSIONED or "/" not in version:
        return None
    return version.split("/", 1)[0]
