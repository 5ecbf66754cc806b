"""The physics of the trial: a firm grasp holds still, the protocol is a function of time (not
of steps), the stress check applies the success rule, and the trial has a version."""

import dataclasses
import re
import sys
from pathlib import Path

import numpy as np
import pybullet as pb
import pytest
import torch

from simulators.grasping.hand.model import HandGeometry
from simulators.grasping.hand.protocol import Hold, TrialConfig
from simulators.grasping.hand.robotiq import Robotiq3F
from simulators.grasping.hand.trial import GraspTrial
from simulators.grasping.hand.version import trial_version
from simulators.grasping.world.scene import World, sample_latent
from tests.test_trial import BOXES, _centred_grasp

G = 9.81


@pytest.fixture
def client():
    c = pb.connect(pb.DIRECT)
    yield c
    pb.disconnect(physicsClientId=c)


def _firm_grasp(client, trial, seed, weight_ratio=10.0):
    """A top-down grasp over the centre of box ``seed`` at friction 1, the box made as heavy
    as a tenth of the grip (the total normal force of the fingers); returns the held box's
    weight (N) and the grip (N) after the trial, the hand left holding it."""
    latent = dataclasses.replace(sample_latent(seed, BOXES), lateral_friction=1.0)
    spec = BOXES[latent.object_index]
    x, q = _centred_grasp(latent, 0.5)
    grip = None
    for _ in range(3):  # weight = grip / weight_ratio: the grip barely depends on the mass
        world = World(client, latent, BOXES)
        trial.set_world(world.table_id, world.object_id)
        assert trial.run(x, q, latent.tau, park=False).success
        grip = sum(trial.hold.forces.values())
        mass = grip / weight_ratio / G
        if abs(latent.mass * G * weight_ratio / grip - 1.0) < 0.3:
            return latent.mass * G, grip
        trial.park()
        world.remove()
        density = mass / spec.mass(1.0)
        latent = dataclasses.replace(latent, density=density, mass=spec.mass(density))
    raise AssertionError(f"no box of about a tenth of the grip (grip {grip} N)")


@pytest.mark.parametrize("seed", [0, 2])
def test_a_firm_grasp_holds_still(client, seed):
    """Fingers pressing with about 10 times the object's weight at friction 1 hold it: it moves
    less than 2 mm in the hand in 2 s more of holding (the former trial let it creep at
    several mm/s, a speed set by the solver, not by the grip)."""
    trial = GraspTrial(client)
    weight, grip = _firm_grasp(client, trial, seed)
    assert 7.0 < grip / weight < 14.0
    before = trial.object_in_hand()
    trial.hold_on(2.0)
    moved = np.linalg.norm(trial.object_in_hand() - before)
    assert moved < 0.002, f"moved {1e3 * moved:.2f} mm in 2 s"


def _hold(slip=0.0, speed=0.0, rise=0.1, forces=None) -> Hold:
    forces = {"finger_1": 10.0, "finger_middle": 10.0} if forces is None else forces
    return Hold(rise=rise, slip=slip, speed=speed, forces=forces)


def test_the_success_rule_reads_slip_speed_rise_and_fingers():
    config = TrialConfig(max_speed=0.002)
    assert config.held(_hold())
    assert not config.held(_hold(slip=0.021))
    assert not config.held(_hold(speed=0.005))  # still sliding at the end of the hold
    assert not config.held(_hold(rise=0.05))
    assert not config.held(_hold(forces={"finger_1": 10.0}))  # one finger is not a grasp
    assert not config.held(_hold(forces={"finger_1": 10.0, "finger_2": 0.1}))


def test_the_stress_check_applies_the_success_rule():
    """Touched by the fingers is not held: a stage where the object slid 3 cm, or one finger
    alone still touches it, fails the stress check, as a success rule would."""
    config = TrialConfig(max_speed=0.002)
    fine = [_hold()] * 6
    assert config.survives(fine)
    for stage in range(6):
        slid = list(fine)
        slid[stage] = _hold(slip=0.03)
        assert not config.survives(slid)
        one_finger = list(fine)
        one_finger[stage] = _hold(forces={"finger_1": 20.0})
        assert not config.survives(one_finger)
    moving = list(fine)
    moving[2] = _hold(speed=0.05)  # sliding during a 1 g pull, at rest again afterwards
    assert config.survives(moving)
    moving[-1] = _hold(speed=0.05)  # still sliding once upright again
    assert not config.survives(moving)


def test_sim_throughput_stress_check_uses_the_trial_rule(monkeypatch):
    """benchmarks/sim_throughput.py counts a success as held only if the trial's stress check
    (its success rule) says so, not because some finger still touches the object."""
    sys.path.insert(0, str(Path(__file__).parent.parent / "benchmarks"))
    import sim_throughput

    from simulators.grasping import GraspSimulator

    sim = GraspSimulator("test")
    try:
        scene = sim.sample_scene(0)
        torch.manual_seed(0)
        win = next(h for h in sim.prior(scene).sample((20,)).double().numpy()
                   if sim.simulate(h, scene).success)  # fmt: skip
        held = sim_throughput._stress(sim, scene, win)
        assert held == sim.trial.config.survives(_replay_stress(sim, scene, win))
        slid = [_hold(slip=0.03)] * 6  # fingers still on it, but 3 cm out of place
        monkeypatch.setattr(type(sim.trial), "stress_holds", lambda self: slid)
        assert not sim_throughput._stress(sim, scene, win)
    finally:
        sim.close()


def _replay_stress(sim, scene, h) -> list[Hold]:
    sim.world(scene.latent)
    assert sim.trial.run(h[:3], h[3:], scene.latent.tau, park=False).success
    holds = sim.trial.stress_holds()
    sim.trial.park()
    return holds


def test_durations_are_times_not_steps(client):
    """Refining the time step keeps every duration of the protocol: at 1/960 s a centred grasp
    on a box still closes, lifts and holds (with step counts the fingers would stop after a
    quarter of the closing time)."""
    config = TrialConfig(time_step=1 / 960, solver_iterations=30)
    coarse = TrialConfig(time_step=1 / 240)
    assert config.steps(config.close_time) == 4 * coarse.steps(coarse.close_time)
    assert config.hold_steps == 960 and config.lift_steps == 4 * coarse.lift_steps
    trial = GraspTrial(client, config=config)
    latent = sample_latent(0, BOXES)
    world = World(client, latent, BOXES)
    trial.set_world(world.table_id, world.object_id)
    x, q = _centred_grasp(latent, 0.5)
    assert trial.run(x, q, latent.tau).success


@pytest.mark.parametrize("profile", ["constant", "minimum_jerk"])
def test_lift_profiles_rise_by_the_lift_height(profile):
    config = TrialConfig(lift_profile=profile)
    n = config.lift_steps
    rise = np.array([config.lift_fraction(i) for i in range(n + 1)])
    assert rise[0] == 0.0 and rise[-1] == pytest.approx(1.0)
    assert np.all(np.diff(rise) >= 0)
    assert config.lift_fraction(n + 5) == pytest.approx(1.0)  # held at the top afterwards
    # speed and acceleration in units of the lift height over the lift's duration
    speed = np.diff(rise) * n
    accel = np.diff(rise, 2) * n * n
    if profile == "constant":  # one speed throughout
        np.testing.assert_allclose(rise, np.arange(n + 1) / n, rtol=0, atol=1e-12)
    else:  # minimum jerk: at rest and unaccelerated at both ends, symmetric, peak speed 15/8
        assert rise[1] < 1e-3 and 1.0 - rise[-2] < 1e-3
        assert abs(accel[0]) < 1.0 and abs(accel[-1]) < 1.0
        np.testing.assert_allclose(rise + rise[::-1], 1.0, rtol=0, atol=1e-12)
        assert speed.max() == pytest.approx(15 / 8, abs=1e-3)


def test_trial_version_changes_with_every_physics_field():
    base = trial_version()
    default = Robotiq3F().default_trial()
    assert re.fullmatch(r"robotiq_3f/\d+-[0-9a-f]{8}", base)
    assert trial_version(default) == base == trial_version(None, HandGeometry())
    changed = [
        dataclasses.replace(default, time_step=default.time_step / 2),
        dataclasses.replace(default, solver_iterations=default.solver_iterations + 1),
        dataclasses.replace(default, max_slip=0.01),
        dataclasses.replace(default, max_speed=0.01),
        dataclasses.replace(default, grip="motor" if default.grip == "torque" else "torque"),
        dataclasses.replace(
            default, controller=dataclasses.replace(default.controller, torque_scale=0.06)
        ),
    ]
    versions = {trial_version(c) for c in changed}
    assert base not in versions and len(versions) == len(changed)
    heavier = HandGeometry(masses=(1.3, 0.1, 0.15, 0.15, 0.05))
    assert trial_version(hand=heavier) != base
    assert trial_version(hand=HandGeometry(finger_friction=0.9)) != base


def test_a_slipping_grasp_ends_the_hold_early(client):
    """Once the object has left the fingers or slid by max_slip the hold stops: the outcome
    cannot become a success, so the remaining steps are not paid for. A slipping grasp takes
    as many steps with a 3 s hold as with the 1 s one."""
    other = pb.connect(pb.DIRECT)  # one hand per client
    try:
        _slipping_takes_the_same_steps(
            [GraspTrial(client), GraspTrial(other, config=TrialConfig(hold_time=3.0))]
        )
    finally:
        pb.disconnect(physicsClientId=other)


def _slipping_takes_the_same_steps(trials):
    for seed in range(12):
        latent = sample_latent(seed, BOXES)
        spec = BOXES[latent.object_index]
        latent = dataclasses.replace(
            latent, lateral_friction=0.2, density=3000.0, mass=spec.mass(3000.0)
        )
        x, q = _centred_grasp(latent, 0.7)
        outs = []
        for trial in trials:
            world = World(trial.client, latent, BOXES)
            trial.set_world(world.table_id, world.object_id)
            outs.append(trial.run(x, q, latent.tau))
            world.remove()
        if outs[0].reason == "slipped" and outs[0].steps > 0:
            assert outs[1].reason == "slipped" and outs[1].steps == outs[0].steps
            return
    pytest.fail("no slipping grasp found")
