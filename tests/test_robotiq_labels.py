"""The Robotiq 3F's labels are pinned: the same trial gives the same outcomes, bit for bit.

``tests/data/robotiq_labels.json`` holds grasps h on scenes of the test object set (draws of
the feasible prior, centred top-down grasps, the same pushed into the table and pulled far
back), each with the outcome (reason, steps) and the final ``Hold`` of the trial that labelled
them, under an explicit ``TrialConfig`` recorded beside them with its ``trial_version``. The
tests run them again: any change of the hand's model, controller, trial or version digest
that would change a label of a committed dataset fails here.

Re-record (only for a deliberate change of the trial, with a new ``TRIAL_PROTOCOL``)::

    python tests/test_robotiq_labels.py --record
"""

from __future__ import annotations

import json
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pybullet as pb
import pytest
import torch

from simulators.grasping.hand.controller import ControllerConfig
from simulators.grasping.hand.frames import top_down_quaternion
from simulators.grasping.hand.protocol import TrialConfig
from simulators.grasping.hand.robotiq import Robotiq3F
from simulators.grasping.hand.trial import GraspTrial
from simulators.grasping.hand.version import trial_version
from simulators.grasping.world.objects import object_set
from simulators.grasping.world.scene import World, sample_latent

FIXTURE = Path(__file__).parent / "data" / "robotiq_labels.json"
SCENES = (0, 1, 2, 3)
PRIOR_DRAWS = 10
#: the version every committed Robotiq dataset carries (``datasets/robotiq_3f-train``)
DATASET_VERSION = "robotiq_3f/2-cd65e292"


def _config(fields: dict) -> TrialConfig:
    fields = dict(fields)
    fields["controller"] = ControllerConfig(**fields["controller"])
    fields["closing_increments"] = tuple(fields["closing_increments"])
    return TrialConfig(**fields)


def _hold(trial: GraspTrial) -> dict | None:
    hold = trial.hold
    if hold is None:
        return None
    return {
        "rise": hold.rise,
        "slip": hold.slip,
        "speed": hold.speed,
        "forces": dict(sorted(hold.forces.items())),
    }


def _run(config: TrialConfig, pairs: list[dict]) -> list[dict]:
    """Run each pair's trial in a fresh world of its scene; outcome and final hold."""
    objects = object_set("test")
    client = pb.connect(pb.DIRECT)
    try:
        trial = GraspTrial(client, config=config)
        out, world = [], None
        for pair in pairs:
            if world is None or world.latent.seed != pair["scene"]:
                if world is not None:
                    world.remove()
                world = World(client, sample_latent(pair["scene"], objects), objects)
                trial.set_world(world.table_id, world.object_id)
            h = np.asarray(pair["h"], dtype=float)
            outcome = trial.run(h[:3], h[3:], world.latent.tau)
            out.append({"reason": outcome.reason, "steps": outcome.steps, "hold": _hold(trial)})
        return out
    finally:
        pb.disconnect(physicsClientId=client)


def _pairs() -> list[dict]:
    """The grasps of the fixture: prior draws and three made grasps per scene."""
    from simulators.grasping.simulator import GraspSimulator

    pairs = []
    with GraspSimulator(object_set="test") as sim:
        for seed in SCENES:
            scene = sim.sample_scene(seed)
            torch.manual_seed(seed)
            draws = sim.prior(scene).sample((PRIOR_DRAWS,)).double().numpy()
            for h in draws:
                h[3:] /= np.linalg.norm(h[3:])
                pairs.append({"scene": seed, "kind": "prior", "h": h.tolist()})
            latent = scene.latent
            top = float(scene.bbox[1][2])
            centre = np.array([*latent.object_position()[:2], 0.6 * top])
            q = top_down_quaternion(latent.object_world_yaw())
            made = {"centred": centre, "into_table": centre - [0, 0, 0.6 * top + 0.03]}
            made["far_above"] = centre + [0, 0, 0.4 * top + 0.12]
            for kind, x in made.items():
                pairs.append({"scene": seed, "kind": kind, "h": [*x.tolist(), *q.tolist()]})
    return pairs


def record() -> None:
    """Write the fixture from the current code (module docstring)."""
    config = Robotiq3F().default_trial()
    pairs = _pairs()
    results = _run(config, pairs)
    for pair, result in zip(pairs, results, strict=True):
        pair.update(result)
    FIXTURE.parent.mkdir(exist_ok=True)
    payload = {"config": asdict(config), "version": trial_version(config), "pairs": pairs}
    FIXTURE.write_text(json.dumps(payload, indent=1) + "\n")


@pytest.fixture(scope="module")
def fixture() -> dict:
    return json.loads(FIXTURE.read_text())


def test_the_fixture_covers_every_hand_outcome(fixture):
    reasons = {p["reason"] for p in fixture["pairs"]}
    assert {"success", "slipped", "collision", "no_contact"} <= reasons
    assert len(fixture["pairs"]) >= 40


def test_the_robotiq_trial_version_is_unchanged(fixture):
    """Its form and digest for the recorded config, the hand's default trial, and for the
    config of the datasets."""
    config = _config(fixture["config"])
    assert config == Robotiq3F().default_trial()
    assert trial_version(config) == fixture["version"] == DATASET_VERSION == trial_version()
    assert fixture["version"].startswith("robotiq_3f/2-")


@pytest.mark.slow
def test_the_robotiq_labels_are_unchanged(fixture):
    """Every pair gives the recorded reason and steps exactly, and the final hold's numbers to
    1e-12 relative: their last bit follows the CPU's vector instructions (numpy's reductions),
    which the physics' outcome does not (an AMD EPYC gives a slip 1 ulp below the one
    recorded), while any change of the physics moves them by far more."""
    config = _config(fixture["config"])
    results = _run(config, fixture["pairs"])
    for pair, result in zip(fixture["pairs"], results, strict=True):
        where = (pair["scene"], pair["kind"], pair["h"])
        assert (result["reason"], result["steps"]) == (pair["reason"], pair["steps"]), where
        want, got = pair["hold"], result["hold"]
        assert (got is None) == (want is None), where
        if want is not None:
            assert got["forces"].keys() == want["forces"].keys(), where
            numbers = [(got[k], want[k]) for k in ("rise", "slip", "speed")]
            numbers += [(got["forces"][k], v) for k, v in want["forces"].items()]
            for a, b in numbers:
                assert a == pytest.approx(b, rel=1e-12, abs=1e-15), where


if __name__ == "__main__":
    if sys.argv[1:] != ["--record"]:
        raise SystemExit(f"usage: python {sys.argv[0]} --record")
    record()
