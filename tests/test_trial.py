"""Grasp trials in a world built from latent variables z (no cameras)."""

import dataclasses
import time

import numpy as np
import pybullet as pb
import pytest

from simulators.grasping.hand import top_down_quaternion
from simulators.grasping.meshes import hull_mesh
from simulators.grasping.objects import ObjectSet, make_spec, object_set
from simulators.grasping.procedural import box_points
from simulators.grasping.scene import World, sample_latent
from simulators.grasping.trial import REASONS, GraspTrial

BOX_SIZES = [(0.05, 0.06, 0.07), (0.04, 0.08, 0.05), (0.07, 0.05, 0.06), (0.06, 0.06, 0.09)]


def _box(i: int):
    vertices, faces = hull_mesh(box_points(*BOX_SIZES[i]))
    return make_spec(f"boxes/{i}", vertices, faces, "test:box", is_convex=True)


BOXES = ObjectSet("boxes", len(BOX_SIZES), _box)


@pytest.fixture(scope="module")
def client():
    c = pb.connect(pb.DIRECT)
    yield c
    pb.disconnect(physicsClientId=c)


@pytest.fixture(scope="module")
def trial(client):
    return GraspTrial(client)


def _world(client, trial, seed, objects=BOXES, index=None):
    latent = sample_latent(seed, objects)
    if index is not None:
        spec = objects[index]
        latent = dataclasses.replace(latent, object_index=index, object_name=spec.name,
                                     mass=spec.mass(latent.density))
    world = World(client, latent, objects)
    trial.set_world(world.table_id, world.object_id)
    return world


def test_top_down_grasp_centred_on_a_box_succeeds(client, trial):
    """At least 95% of 20 random z (box, table and object pose, tau, mu, gamma)."""
    wins = []
    for seed in range(20):
        world = _world(client, trial, seed)
        latent = world.latent
        centre = latent.object_position() + [0, 0, BOXES[latent.object_index].extents[2] / 2]
        yaw = np.random.default_rng(seed).uniform(0, 2 * np.pi)
        wins.append(trial.run(centre, top_down_quaternion(yaw), latent.tau).success)
        world.remove()
    assert np.mean(wins) >= 0.95


def test_grasp_far_from_the_object_never_succeeds(client, trial):
    for seed in range(4):
        world = _world(client, trial, 100 + seed)
        p = world.latent.object_position()
        away = p + 0.20 * np.array([np.cos(seed), np.sin(seed), 0]) + [0, 0, 0.03]
        out = trial.run(away, top_down_quaternion(0.3 * seed), world.latent.tau)
        assert not out.success and out.reason in ("no_contact", "collision")
        assert out.steps == 0  # out of the fingers' reach: decided without physics
        world.remove()


def test_collision_at_pregrasp_is_decided_without_stepping(client, trial):
    world = _world(client, trial, 7)
    p = world.latent.object_position()
    up = np.array([1.0, 0.0, 0.0, 0.0])  # approach along +z of S: from under the table
    side = np.array([np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0])  # palm into the table
    start = time.perf_counter()
    outs = [trial.run(p + [0, 0, 0.02], q, 37.0) for q in (up, side) * 50]
    per_trial = (time.perf_counter() - start) / len(outs)
    assert all(o.reason == "collision" and o.steps == 0 for o in outs)
    assert per_trial < 2e-3
    world.remove()


def test_trials_are_reproducible_and_independent(client, trial):
    world = _world(client, trial, 3)
    latent = world.latent
    centre = latent.object_position() + [0.005, -0.004, 0.03]
    h = (centre, top_down_quaternion(0.4))
    first = trial.run(*h, latent.tau, park=False)
    pose_first = pb.getBasePositionAndOrientation(world.object_id, physicsClientId=client)
    trial.run(centre + [0.02, 0.0, 0.0], top_down_quaternion(1.3), latent.tau)  # another trial
    second = trial.run(*h, latent.tau, park=False)
    pose_second = pb.getBasePositionAndOrientation(world.object_id, physicsClientId=client)
    assert first == second
    assert pose_first == pose_second  # bit-identical: the state is restored between trials
    assert first.reason in REASONS
    world.remove()


def test_pybullet_data_object_can_be_grasped(client, trial):
    """A third-party object (the duck of pybullet_data) loads and one top-down grasp lifts it."""
    objects = object_set("pybullet:objects")
    index = [s.name for s in (objects[i] for i in range(len(objects)))].index(
        "pybullet:objects/duck_vhacd")
    world = _world(client, trial, 11, objects, index)
    latent = world.latent
    height = objects[index].extents[2]
    reasons = []
    for frac in (0.3, 0.6):
        for yaw in (0.0, np.pi / 2):
            centre = latent.object_position() + [0, 0, frac * height]
            q = top_down_quaternion(yaw + latent.object_world_yaw())
            reasons.append(trial.run(centre, q, latent.tau).reason)
    assert "success" in reasons, reasons
    world.remove()


@pytest.mark.parametrize("tau", [35.0, 40.0])
def test_latent_torque_sets_the_grip(client, trial, tau):
    """Holding a box, each finger's joint_1 motor pushes at its limit 0.05 tau N m."""
    world = _world(client, trial, 1)
    latent = world.latent
    centre = latent.object_position() + [0, 0, BOXES[latent.object_index].extents[2] / 2]
    assert trial.run(centre, top_down_quaternion(0.2), tau, park=False).success
    joints = [js[0] for js in trial.controller.finger_joints.values()]
    torques = [s[3] for s in pb.getJointStates(trial.hand, joints, physicsClientId=client)]
    assert max(abs(t) for t in torques) == pytest.approx(0.05 * tau, rel=1e-3)
    assert min(abs(t) for t in torques) > 0.5 * 0.05 * tau
    world.remove()
