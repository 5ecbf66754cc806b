"""Latent variables z ~ p(z) and the PyBullet world they describe."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pybullet as pb
import pytest

from simulators.grasping.world.objects import object_set
from simulators.grasping.world.scene import Latent, SceneConfig, World, sample_latent


@pytest.fixture(scope="module")
def objects():
    return object_set("train", size=40)


@pytest.fixture(scope="module")
def latents(objects):
    return [sample_latent(seed, objects) for seed in range(3000)]


@pytest.fixture()
def client():
    cid = pb.connect(pb.DIRECT)
    yield cid
    pb.disconnect(cid)


def test_same_seed_same_latent(objects):
    a, b = sample_latent(7, objects), sample_latent(7, objects)
    assert a == b and isinstance(a, Latent) and a.seed == 7
    assert sample_latent(8, objects) != a
    c = sample_latent(np.random.default_rng(3), objects)
    assert c == sample_latent(c.seed, objects)
    with pytest.raises(ValueError, match="rng_or_seed"):
        sample_latent(1.5, objects)


def test_latent_marginals_match_the_paper(latents, objects):
    table = np.array([z.table_xy for z in latents])
    assert np.abs(table.mean(0)).max() < 0.0006
    np.testing.assert_allclose(table.std(0), 0.008, rtol=0.06)
    yaw = np.degrees([z.table_yaw for z in latents])
    assert -5 <= yaw.min() and yaw.max() <= 5 and abs(yaw.mean()) < 0.2
    assert np.std(yaw) == pytest.approx(10 / math.sqrt(12), rel=0.05)
    obj_yaw = np.array([z.object_yaw for z in latents])
    assert 0 <= obj_yaw.min() and obj_yaw.max() < 2 * math.pi
    assert obj_yaw.mean() == pytest.approx(math.pi, rel=0.04)
    tau = np.array([z.tau for z in latents])
    assert 35 <= tau.min() and tau.max() <= 40 and tau.mean() == pytest.approx(37.5, abs=0.1)
    mu = np.array([z.lateral_friction for z in latents])
    assert 1 <= mu.min() and mu.max() <= 2 and mu.mean() == pytest.approx(1.5, abs=0.02)
    eta = np.array([z.eta for z in latents])
    assert eta.mean() == pytest.approx(0.002, abs=1e-5)
    assert eta.std() == pytest.approx(0.0001, rel=0.06)
    for z in latents[:50]:
        assert z.spinning_friction == pytest.approx(z.eta * z.lateral_friction)
        spec = objects[z.object_index]
        assert z.object_name == spec.name
        assert z.mass == pytest.approx(z.density * spec.volume)
    counts = np.bincount([z.object_index for z in latents], minlength=len(objects))
    assert counts.min() > 0.5 * len(latents) / len(objects)


def test_objects_stay_inside_the_workspace(latents, objects):
    half = 0.15 - SceneConfig().workspace_margin
    for z in latents[:500]:
        centre = z.object_position()
        assert centre[2] == 0.0
        assert np.all(np.abs(centre[:2]) + objects[z.object_index].xy_radius <= half + 1e-12)


def test_literal_object_position_is_uniform_on_the_square(objects):
    config = SceneConfig(keep_inside_workspace=False)
    xy = np.array([sample_latent(s, objects, config).object_xy for s in range(2000)])
    assert np.abs(xy).max() <= 0.15
    np.testing.assert_allclose(xy.std(0), 0.30 / math.sqrt(12), rtol=0.06)


def test_config_is_checked():
    with pytest.raises(ValueError, match="tau"):
        SceneConfig(tau=(40.0, 35.0))


def test_world_object_rests_on_the_table(objects, client):
    for seed in range(20):
        world = World(client, sample_latent(seed, objects), objects)
        before = world.meshes()[1][0]
        assert before[:, 2].min() == pytest.approx(SceneConfig().rest_clearance, abs=1e-9)
        for _ in range(100):
            pb.stepSimulation(physicsClientId=client)
        after = world.meshes(current=True)[1][0]
        assert np.abs(after - before).max() < 0.002, world.spec.name
        world.remove()
    assert pb.getNumBodies(physicsClientId=client) == 0


def test_world_meshes_and_bodies(objects, client):
    latent = sample_latent(5, objects)
    world = World(client, latent, objects)
    (table_v, table_f), (obj_v, obj_f) = world.meshes()
    assert table_v.shape == (8, 3) and table_f.shape == (12, 3)
    assert table_v[:, 2].max() == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(table_v[:, :2].mean(0), latent.table_xy, atol=1e-12)
    assert obj_f is world.spec.faces
    position, quat = world.initial_object_pose()
    np.testing.assert_allclose(world.object_pose()[0], position, atol=1e-6)
    np.testing.assert_allclose(np.abs(world.object_pose()[1] @ quat), 1.0, atol=1e-6)
    aabb_low, aabb_high = pb.getAABB(world.table_id, physicsClientId=client)
    assert aabb_high[2] == pytest.approx(0.0, abs=1e-6)
    other = dataclasses.replace(latent, object_name="something else")
    with pytest.raises(ValueError, match="something else"):
        World(client, other, objects)


def test_reset_restores_the_pose_exactly(objects, client):
    world = World(client, sample_latent(11, objects), objects)
    start = pb.getBasePositionAndOrientation(world.object_id, physicsClientId=client)
    pb.resetBaseVelocity(world.object_id, [0.3, -0.2, 1.0], [2.0, 1.0, 0.5], physicsClientId=client)
    for _ in range(50):
        pb.stepSimulation(physicsClientId=client)
    moved = pb.getBasePositionAndOrientation(world.object_id, physicsClientId=client)
    assert np.linalg.norm(np.subtract(moved[0], start[0])) > 0.01
    world.reset()
    assert pb.getBasePositionAndOrientation(world.object_id, physicsClientId=client) == start
    velocity = pb.getBaseVelocity(world.object_id, physicsClientId=client)
    assert np.abs(np.concatenate(velocity)).max() == 0.0
