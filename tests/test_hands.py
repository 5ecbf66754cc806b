"""The hand interface: the registry, what each hand tells the pipeline, and that nothing
outside ``hand/`` knows which hand it is."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from simulators.grasping.hand.base import Hand
from simulators.grasping.hand.hands import as_hand, get_hand, hand_names, register_hand
from simulators.grasping.hand.model import HandGeometry
from simulators.grasping.hand.protocol import TrialConfig
from simulators.grasping.hand.robotiq import Robotiq3F
from simulators.grasping.hand.version import hand_of_version, trial_version

ROOT = Path(__file__).resolve().parents[1]
#: what only a hand's own module may name: its fingers, phalanges, palm, the Robotiq's joints
HAND_WORDS = re.compile(r"finger|phalan|palm|joint_[123]|scissor", re.IGNORECASE)


def test_no_module_outside_hand_names_a_finger_a_palm_or_the_robotiqs_joints():
    hand = ROOT / "simulators" / "grasping" / "hand"
    found = [
        f"{path.relative_to(ROOT)}:{i}: {line.strip()}"
        for path in (ROOT / "simulators").rglob("*.py")
        if hand not in path.parents
        for i, line in enumerate(path.read_text().splitlines(), 1)
        if HAND_WORDS.search(line)
    ]
    assert found == []
    # the check finds such a line where there is one
    assert HAND_WORDS.search("self.arm.set_joints(q, fingers=False)")


def test_the_registry_knows_both_hands_and_names_them_in_its_errors():
    assert {"robotiq_3f", "parallel_jaw"} <= set(hand_names())
    assert isinstance(get_hand(), Robotiq3F)
    with pytest.raises(ValueError, match="unknown hand 'thumb'.*parallel_jaw.*robotiq_3f"):
        get_hand("thumb")
    with pytest.raises(TypeError, match="subclass of Hand"):
        register_hand(dict)
    assert as_hand(None) == Robotiq3F() == as_hand("robotiq_3f")
    assert as_hand(HandGeometry(finger_friction=0.5)).geometry.finger_friction == 0.5
    with pytest.raises(TypeError, match="a hand is"):
        as_hand(3.0)


def test_a_second_hand_of_a_taken_name_is_refused():
    @dataclass(frozen=True)
    class Impostor(Robotiq3F):
        geometry: HandGeometry = field(default_factory=HandGeometry)

    with pytest.raises(ValueError, match="registered already"):
        register_hand(Impostor)
    register_hand(Robotiq3F)  # the same class again is a no-op


@pytest.mark.parametrize("name", ["robotiq_3f", "parallel_jaw"])
def test_every_hand_answers_the_interface(name):
    hand = get_hand(name)
    assert isinstance(hand, Hand) and hand.name == name
    assert hand.urdf().startswith('<?xml version="1.0"?>')
    assert hand.link_names()[0] == hand.base_link
    assert set(hand.open_joint_angles()) <= set(hand.joint_names())
    modes = hand.prior_modes()
    assert modes.ndim == 2 and modes.shape[1] == 4
    np.testing.assert_allclose(np.linalg.norm(modes, axis=1), 1.0, atol=1e-12)
    assert hand.tcp_offset.shape == (3,) and hand.tcp_offset[2] > 0 and hand.mount_depth > 0
    (shape, low, high) = hand.lattice
    assert len(shape) == 3 and all(lo < hi for lo, hi in zip(low, high, strict=True))
    assert len(hand.fingers) >= 2
    version = trial_version(TrialConfig(), hand)
    assert version.startswith(f"{name}/{hand.protocol}-") and hand_of_version(version) == name
    assert hash(hand) == hash(get_hand(name))  # hashable: the clearance caches key on it


def test_the_trial_versions_of_the_two_hands_differ_and_name_their_hand():
    robotiq, jaw = trial_version(), trial_version(hand="parallel_jaw")
    assert robotiq.startswith("robotiq_3f/") and jaw.startswith("parallel_jaw/1-")
    assert hand_of_version("unversioned") is None


def test_an_unknown_hand_is_a_clear_error_of_the_simulator():
    from simulators.grasping.simulator import GraspSimulator

    with pytest.raises(ValueError, match="known hands are parallel_jaw, robotiq_3f"):
        GraspSimulator(object_set="test", hand="thumb")


def test_a_hand_labels_with_its_own_default_trial_unless_given_another():
    """A hand's ``trial_numerics`` set the trial of its simulator, its ``GraspTrial`` and its
    trial version; a trial passed explicitly is kept."""
    import pybullet as pb

    from simulators.grasping.hand.parallel_jaw import ParallelJaw
    from simulators.grasping.hand.trial import GraspTrial
    from simulators.grasping.simulator import GraspSimulator, SimulatorConfig

    @dataclass(frozen=True)
    class FineJaw(ParallelJaw):
        trial_numerics = (1.0 / 960.0, 150)

    fine = FineJaw()
    expected = TrialConfig(time_step=1.0 / 960.0, solver_iterations=150)
    assert fine.default_trial() == expected and ParallelJaw().default_trial() == TrialConfig()
    assert get_hand("robotiq_3f").default_trial() == TrialConfig(solver_iterations=150)
    assert SimulatorConfig(hand=fine).trial == expected
    assert (
        trial_version(hand=fine)
        == trial_version(expected, fine)
        != trial_version(hand=ParallelJaw())
    )
    own = TrialConfig(time_step=1.0 / 480.0, solver_iterations=30)
    assert SimulatorConfig(trial=own, hand=fine).trial == own
    with GraspSimulator("test", hand=fine) as sim:
        assert sim.config.trial == expected
    with GraspSimulator("test", SimulatorConfig(trial=own), hand=fine) as sim:
        assert sim.config.trial == own
    client = pb.connect(pb.DIRECT)
    try:
        assert GraspTrial(client, hand=fine).config == expected
    finally:
        pb.disconnect(physicsClientId=client)
