"""Grasp trials in a world built from latent variables z (no cameras)."""

import dataclasses

import numpy as np
import pybullet as pb
import pytest
import torch
from box_objects import BOXES

from simulators.grasping.hand.frames import top_down_quaternion
from simulators.grasping.hand.trial import REASONS, GraspTrial, TrialConfig
from simulators.grasping.simulator import GraspSimulator, SimulatorConfig, check_grasps
from simulators.grasping.world.objects import object_set
from simulators.grasping.world.scene import World, sample_latent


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
        latent = dataclasses.replace(
            latent, object_index=index, object_name=spec.name, mass=spec.mass(latent.density)
        )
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


def _centred_grasp(latent, depth: float = 0.5):
    """A top-down grasp over the box's centre, its TCP at ``depth`` of the box's height."""
    height = BOXES[latent.object_index].extents[2]
    yaw = latent.object_world_yaw()
    return latent.object_position() + [0, 0, depth * height], top_down_quaternion(yaw)


def test_the_hand_goes_to_h_deeper_collides_and_farther_misses(client, trial):
    """h's depth matters: a success pushed 3 cm deeper along the approach runs the fingers into
    the table, and pulled back far enough the fingers close on nothing."""
    for seed in range(3):
        world = _world(client, trial, seed)
        latent = world.latent
        x, q = _centred_grasp(latent, 0.3)
        approach = np.array([0.0, 0.0, -1.0])
        assert trial.run(x, q, latent.tau).success
        assert trial.run(x + 0.03 * approach, q, latent.tau).reason == "collision"
        height = BOXES[latent.object_index].extents[2]
        far = x - (0.7 * height + 0.08) * approach  # fingertips 8 cm above the box
        assert trial.run(far, q, latent.tau).reason == "no_contact"
        world.remove()


def test_a_grasp_that_falls_during_the_hold_is_not_a_success():
    """A slippery, heavy box held for 0.17 s counts as held; after the 1 s hold of the default
    trial it has slid out of the hand. (With a converged solver most grasps hold or fall at
    once; friction near the limit gives the few that fall late.)"""
    clients = [pb.connect(pb.DIRECT) for _ in range(2)]  # one hand per client
    try:
        trials = [
            GraspTrial(clients[0], config=TrialConfig(hold_time=0.17)),
            GraspTrial(clients[1]),
        ]
        found = False
        for mu, density in [(0.5, 1500.0), (0.6, 3000.0), (0.3, 1500.0)]:
            for seed in range(6):
                latent = sample_latent(seed, BOXES)
                spec = BOXES[latent.object_index]
                latent = dataclasses.replace(
                    latent, lateral_friction=mu, density=density, mass=spec.mass(density)
                )
                x, q = _centred_grasp(latent, 0.7)
                outcomes = []
                for c, trial in zip(clients, trials, strict=True):
                    world = World(c, latent, BOXES)
                    trial.set_world(world.table_id, world.object_id)
                    outcomes.append(trial.run(x, q, latent.tau))
                    world.remove()
                if outcomes[0].success and outcomes[1].reason == "slipped":
                    found = True
                    break
            if found:
                break
        assert found
    finally:
        for c in clients:
            pb.disconnect(physicsClientId=c)


def test_a_finger_closing_on_nothing_stops_at_the_palm(client, trial):
    """Self-collision is on: fingers that close in free space end on the palm or on each
    other, not through them."""
    world = _world(client, trial, 0)
    far = world.latent.object_position() + [0.0, 0.0, 0.25]
    trial.reset()
    trial._place_hand(far, top_down_quaternion())
    trial.controller.start_closing(37.5)
    for _ in range(trial.config.steps(6.0)):  # the phalanges curl on after joint_1 stops
        pb.stepSimulation(physicsClientId=client)
        trial.controller.update(set(), 1)
    contacts = pb.getContactPoints(trial.hand, trial.hand, physicsClientId=client)
    assert contacts  # the fingers rest on the palm or each other
    assert min(ct[8] for ct in contacts) > -0.005  # penetration below 5 mm
    world.remove()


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
    outs = [trial.run(p + [0, 0, 0.02], q, 37.0) for q in (up, side) * 50]
    assert all(o.reason == "collision" and o.steps == 0 for o in outs)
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
    """A third-party object (the duck of pybullet_data) loads, and some of 40 draws of the
    feasible prior over its true shape lift and hold it."""
    from simulators.grasping.prior import scene_prior
    from simulators.grasping.world.objects import world_mesh

    objects = object_set("pybullet:objects")
    index = [s.name for s in (objects[i] for i in range(len(objects)))].index(
        "pybullet:objects/duck_vhacd"
    )
    world = _world(client, trial, 11, objects, index)
    latent = world.latent
    vertices, _ = world_mesh(objects[index], latent.object_position(), latent.object_world_yaw())
    prior = scene_prior(vertices.min(0), vertices.max(0), torch.as_tensor(vertices).float())
    torch.manual_seed(0)
    hs = check_grasps(prior.sample((40,)).double().numpy())
    reasons = []
    for h in hs:  # until the first success
        reasons.append(trial.run(h[:3], h[3:], latent.tau).reason)
        if reasons[-1] == "success":
            break
    assert "success" in reasons, reasons
    world.remove()


@pytest.mark.parametrize("tau", [35.0, 40.0])
def test_latent_torque_sets_the_grip(client, trial, tau):
    """Once closed on a box, the joint_1 motors push up to their limit 0.05 tau N m."""
    world = _world(client, trial, 1)
    latent = world.latent
    centre, q = _centred_grasp(latent)
    joints = [js[0] for js in trial.controller.finger_joints.values()]
    torques = []

    def at_grasp(stage):
        states = pb.getJointStates(trial.hand, joints, physicsClientId=client)
        torques.extend(abs(s[3]) for s in states)

    assert trial.run(centre, q, tau, observe=at_grasp).success
    assert max(torques) <= 0.05 * tau * (1 + 1e-3)  # the latent's limit holds
    assert sorted(torques)[-2] > 0.2 * 0.05 * tau  # a second finger pushes too
    world.remove()


# ------------------------------------------------------------- independence of trials
# Train scenes whose objects are compounds of convex parts (t_shape, mug), where Bullet's
# per-part contact caches survive restoreState, and one convex object (capsule).
HISTORY_SEEDS = (1, 3, 4, 0)


class _Worlds:
    """One world at a time in a client, rebuilt when another scene's grasp comes."""

    def __init__(self, client, trial):
        self.client, self.trial, self.world = client, trial, None

    def run(self, latent, h):
        """Outcome and final object pose (position (3,), xyzw (4,)) of grasp h (7,)."""
        if self.world is None or self.world.latent != latent:
            if self.world is not None:
                self.world.remove()
            self.world = World(self.client, latent, TRAIN)
            self.trial.set_world(self.world.table_id, self.world.object_id)
        out = self.trial.run(h[:3], h[3:], latent.tau, park=False)
        pose = pb.getBasePositionAndOrientation(self.world.object_id, physicsClientId=self.client)
        return out, np.concatenate(pose)

    def close(self):
        if self.world is not None:
            self.world.remove()
            self.world = None


#: History and repeatability are properties of how a trial saves and restores its state, not
#: of its numerics: their tests run the 60-iteration trial, 2.3 times cheaper than the default.
QUICK = TrialConfig(solver_iterations=60)


def _fresh_run(latent, h):
    client = pb.connect(pb.DIRECT)
    try:
        return _Worlds(client, GraspTrial(client, config=QUICK)).run(latent, h)
    finally:
        pb.disconnect(physicsClientId=client)


TRAIN = object_set("train")


def _prior_grasps(latent, n, seed):
    """n grasps (n, 7) from the grasp prior over the object's true bounding box."""
    from simulators.grasping.prior import scene_prior
    from simulators.grasping.world.objects import world_mesh

    spec = TRAIN[latent.object_index]
    world_vertices, _ = world_mesh(spec, latent.object_position(), latent.object_world_yaw())
    points = torch.as_tensor(world_vertices, dtype=torch.float32)
    prior = scene_prior(world_vertices.min(axis=0), world_vertices.max(axis=0), points)
    torch.manual_seed(seed)
    h = prior.sample((n,)).double().numpy()
    h[:, 3:] /= np.linalg.norm(h[:, 3:], axis=1, keepdims=True)
    return h


@pytest.fixture
def own_client():
    """A client of its own: one hand per client, as in the simulator."""
    c = pb.connect(pb.DIRECT)
    yield c
    pb.disconnect(physicsClientId=c)


def test_trial_outcome_does_not_depend_on_earlier_trials(own_client):
    """Grasps with mixed outcomes give the same outcome and, bit for bit, the same final object
    pose in order, in reverse order (other scenes and grasps in between) and each in a fresh
    client."""
    latents = [sample_latent(s, TRAIN) for s in HISTORY_SEEDS]
    assert sum(not TRAIN[lat.object_index].is_convex for lat in latents) >= 2
    worlds = _Worlds(own_client, GraspTrial(own_client, config=QUICK))
    chosen, first = [], []
    for k, latent in enumerate(latents):  # the pass that picks grasps is history too
        picked = {"success": 0, "slipped": 0}
        for h in _prior_grasps(latent, 60, k):
            out, pose = worlds.run(latent, h)
            if picked.get(out.reason, 2) < 2:
                chosen.append((latent, h))
                first.append((out, pose))
                picked[out.reason] += 1
            if min(picked.values()) == 2:
                break
    in_order = [worlds.run(*lh) for lh in chosen]
    reverse = [worlds.run(*lh) for lh in chosen[::-1]][::-1]
    worlds.close()
    fresh = [_fresh_run(*lh) for lh in chosen]
    reasons = [out.reason for out, _ in fresh]
    assert len(chosen) >= 8
    assert reasons.count("success") >= 3 and reasons.count("slipped") >= 3, reasons
    for runs in (first, in_order, reverse):
        assert [out for out, _ in runs] == [out for out, _ in fresh]
        np.testing.assert_allclose(
            np.stack([p for _, p in runs]), np.stack([p for _, p in fresh]), rtol=0, atol=1e-9
        )


def test_same_grasp_repeated_gives_one_outcome(own_client):
    """Six trials of one grasp on a compound object in a row: one outcome, one final pose."""
    latent = sample_latent(HISTORY_SEEDS[0], TRAIN)
    worlds = _Worlds(own_client, GraspTrial(own_client, config=QUICK))
    h = _prior_grasps(latent, 60, 0)
    outs = [worlds.run(latent, g)[0].reason for g in h]
    lifted = [i for i, r in enumerate(outs) if r in ("success", "slipped")]
    assert lifted, outs
    runs = [worlds.run(latent, h[lifted[0]]) for _ in range(6)]
    worlds.close()
    assert len({out for out, _ in runs}) == 1
    assert all(np.array_equal(pose, runs[0][1]) for _, pose in runs)


def test_check_grasps_leaves_its_input_alone():
    """Normalising in place would move the caller's quaternion by an ulp at every call."""
    rng = np.random.default_rng(0)
    h = np.concatenate([rng.normal(size=(5, 3)), rng.normal(size=(5, 4))], axis=1)
    h[:, 3:] /= np.linalg.norm(h[:, 3:], axis=1, keepdims=True)
    h[:, 3:] *= 1 + 3e-8  # off unit norm like float32 prior samples, inside the tolerance
    before = h.copy()
    first = check_grasps(h)
    assert np.array_equal(h, before)
    assert np.array_equal(check_grasps(h), first) and np.array_equal(check_grasps(h[0]), first[:1])


def test_simulator_repeats_a_grasp_exactly():
    """Prior samples that lift the object, simulated again and again in one simulator and once
    in a fresh one, give one outcome each, and the grasps are left as they were."""
    with GraspSimulator("train", SimulatorConfig(trial=QUICK)) as sim:
        scene = sim.sample_scene(2)
        torch.manual_seed(0)
        hs = sim.prior(scene).sample((60,)).double().numpy()
        given = hs.copy()
        outs = sim.simulate_many(hs, scene)
        lifted = [i for i, o in enumerate(outs) if o.reason in ("success", "slipped")][:4]
        assert lifted
        repeats = [[sim.simulate(hs[i], scene) for _ in range(4)] for i in lifted]
        assert np.array_equal(hs, given)
    with GraspSimulator("train", SimulatorConfig(trial=QUICK)) as fresh:
        once = [fresh.simulate(hs[i], scene) for i in lifted]
    for i, runs, first in zip(lifted, repeats, once, strict=True):
        assert runs == [outs[i]] * 4 and first == outs[i]
