"""The parallel-jaw gripper through the pipeline: its model, its trial, its prior, its hand
view, the arm carrying it, its data and its baseline."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import numpy as np
import pybullet as pb
import pytest
import torch
from box_objects import BOXES

from sbi_manifold.rotations import quaternion_to_matrix
from simulators.grasping.hand.clearance import open_hand_boxes
from simulators.grasping.hand.frames import closing_axes, top_down_quaternion
from simulators.grasping.hand.parallel_jaw import JawControl, ParallelJaw
from simulators.grasping.hand.sizes import open_width
from simulators.grasping.hand.trial import GraspTrial
from simulators.grasping.hand.version import trial_version
from simulators.grasping.world.scene import World, sample_latent

JAW = ParallelJaw()


@pytest.fixture(scope="module")
def client():
    c = pb.connect(pb.DIRECT)
    yield c
    pb.disconnect(physicsClientId=c)


@pytest.fixture(scope="module")
def trial(client):
    return GraspTrial(client, hand="parallel_jaw")


def _world(client, trial, seed):
    world = World(client, sample_latent(seed, BOXES), BOXES)
    trial.set_world(world.table_id, world.object_id)
    return world


def _across(latent):
    """A top-down grasp 2.5 cm below the box's top, closing across its shorter side."""
    ext = BOXES[latent.object_index].extents
    yaw = latent.object_world_yaw() + (0.0 if ext[0] < ext[1] else np.pi / 2)
    return latent.object_position() + [0, 0, ext[2] - 0.025], top_down_quaternion(yaw)


def test_the_model_has_the_franka_hands_dimensions():
    root = ET.fromstring(JAW.urdf())
    joints = {j.get("name"): j for j in root.iter("joint")}
    moving = [j for j in joints.values() if j.get("type") == "prismatic"]
    assert len(moving) == 2
    for j in moving:
        limit = j.find("limit")
        assert (float(limit.get("lower")), float(limit.get("upper"))) == (0.0, 0.04)
    masses = [float(link.find("inertial/mass").get("value")) for link in root.iter("link")]
    assert sum(masses) == pytest.approx(0.73)
    assert open_width(JAW) == pytest.approx(0.08)  # 80 mm between the open pads
    assert JAW.mount_depth + JAW.tcp_offset[2] == pytest.approx(0.1034)  # flange to TCP
    # the pads straddle the TCP plane, the fingertips 9 mm beyond it
    boxes = open_hand_boxes(JAW)
    assert boxes.corners()[:, 2].max() == pytest.approx(JAW.tip_reach)
    assert JawControl().grip_force(40.0) == pytest.approx(70.0)  # the continuous grip force
    assert JawControl().grip_force(100.0) == 140.0  # the largest


def test_a_grasp_across_a_box_lifts_it_and_holds_it_still(client, trial):
    for seed in range(4):
        world = _world(client, trial, seed)
        out = trial.run(*_across(world.latent), world.latent.tau)
        assert out.reason == "success", seed
        assert trial.hold.rise > 0.095 and trial.hold.slip < 5e-4  # creep under 0.5 mm/s
        assert set(trial.hold.forces) == {"left", "right"}
        assert min(trial.hold.forces.values()) > 55.0  # the grip force of tau in [35, 40]
        world.remove()


def test_a_grasp_that_misses_is_no_contact_and_one_through_the_table_a_collision(client, trial):
    world = _world(client, trial, 1)
    x, q = _across(world.latent)
    above = trial.run(x + [0, 0, 0.10], q, world.latent.tau)
    assert above.reason == "no_contact" and above.steps == 0  # decided without physics
    beside = trial.run(x + [0.0, 0.0, 0.0] + 0.12 * quaternion_to_matrix(q)[:, 1], q, 37.0)
    assert beside.reason == "no_contact"
    deep = trial.run(x - [0, 0, 0.06], q, world.latent.tau)
    assert deep.reason == "collision" and deep.steps == 0
    world.remove()


def test_a_box_wider_than_the_opening_cannot_be_grasped_across_its_width(client, trial):
    world = _world(client, trial, 1)  # a box of 4 x 8 x 5 cm
    ext = BOXES[world.latent.object_index].extents
    assert ext.max() == pytest.approx(0.08)
    x, _ = _across(world.latent)
    long_side = world.latent.object_world_yaw() + (np.pi / 2 if ext[0] < ext[1] else 0.0)
    out = trial.run(x, top_down_quaternion(long_side), world.latent.tau)
    assert out.reason == "collision"  # the pads land on the box's top
    world.remove()


def test_its_prior_modes_close_along_a_horizontal_axis():
    modes = JAW.prior_modes()
    assert modes.shape == (12, 4)
    np.testing.assert_allclose(closing_axes(modes)[:, 2], 0.0, atol=1e-12)
    approach = np.stack([quaternion_to_matrix(m)[:, 2] for m in modes])
    assert (approach[:, 2] < -0.99).sum() == 4  # four top-down spins, eight from the side


@pytest.fixture(scope="module")
def jaw_sim():
    from simulators.grasping.simulator import GraspSimulator

    with GraspSimulator(object_set="test", hand="parallel_jaw") as sim:
        yield sim


def test_its_prior_draws_are_on_the_manifold_and_feasible(jaw_sim):
    scene = jaw_sim.sample_scene(0)
    prior = jaw_sim.prior(scene)
    assert prior.hand == JAW
    h = prior.sample((256,))
    assert h.shape == (256, 7)
    torch.testing.assert_close(h[:, 3:].norm(dim=-1), torch.ones(256), atol=1e-5, rtol=0)
    assert prior.feasible(h).all() and torch.isfinite(prior.log_prob(h)).all()
    low, high = (torch.as_tensor(b, dtype=h.dtype) for b in scene.bbox)
    assert ((h[:, :3] >= low - 1e-6) & (h[:, :3] <= high + 1e-6)).all()
    # its open shape decides feasibility: draws it clears are not all clear of the Robotiq's
    from simulators.grasping.prior import FeasibleGraspPrior

    robotiq = FeasibleGraspPrior(prior.base, prior.points[0], prior.config, "robotiq_3f")
    assert prior.with_margin(0.006).hand == JAW and not robotiq.feasible(h).all()


def test_its_hand_view_lattice_has_the_shape_the_network_reads():
    from simulators.grasping.model.network import GraspNetworkConfig, GraspRatioNetwork

    config = GraspNetworkConfig.for_hand("parallel_jaw")
    assert config.hand_view == JAW.lattice[0] and config.hand == "parallel_jaw"
    net = GraspRatioNetwork(config)
    (shape, low, high) = JAW.lattice
    assert net.lattice.shape == (int(np.prod(shape)), 3)
    assert (net.lattice.min(0).values == torch.tensor(low)).all()
    assert (net.lattice.max(0).values == torch.tensor(high)).all()
    back = GraspNetworkConfig.from_dict(json.loads(json.dumps(config.to_dict())))
    assert back == config
    with pytest.raises(ValueError, match="unknown hand"):
        GraspNetworkConfig(hand="thumb")


def test_its_trial_version_names_it_and_follows_its_settings():
    base = trial_version(hand=JAW)
    assert base.startswith("parallel_jaw/1-") and base != trial_version()
    assert trial_version(hand=ParallelJaw(control=JawControl(force_scale=1.5))) != base
    # the Robotiq's controller parameters are no setting of this hand's trial
    from simulators.grasping.hand.controller import ControllerConfig
    from simulators.grasping.hand.protocol import TrialConfig

    other = TrialConfig(controller=ControllerConfig(torque_scale=0.04))
    assert trial_version(other, JAW) == base and trial_version(other) != trial_version()


def test_the_geometric_baseline_closes_across_the_shortest_horizontal_axis(jaw_sim):
    from simulators.grasping.baselines import geometric_grasp

    scene = jaw_sim.sample_scene(3)
    h = geometric_grasp(scene.volume, hand=JAW)
    pose = scene.volume.object_pose()
    closing = quaternion_to_matrix(h[3:])[:, 0]
    principal = np.array([np.cos(pose[3]), np.sin(pose[3]), 0.0])
    assert abs(closing @ principal) < 1e-6 and abs(closing[2]) < 1e-9
    points = scene.volume.object_points()[:, :2]
    spread = [np.ptp(points @ axis[:2]) for axis in (closing, principal)]
    assert spread[0] <= spread[1]  # across the shorter horizontal side
    assert quaternion_to_matrix(h[3:])[2, 2] == pytest.approx(-1.0)  # top-down
    assert h[2] >= scene.volume.table_height + 0.01 + JAW.tip_reach - 1e-9


def test_the_ur5_carries_the_parallel_jaw(client):
    from simulators.grasping.robot.kinematics import UR5Arm
    from simulators.grasping.robot.ur5 import UR5Config

    arm = UR5Arm(client, hand="parallel_jaw")
    assert UR5Config().tool_length(JAW) == pytest.approx(0.03 + 0.1034)
    flange = arm.link_pose(arm.flange_link)
    tcp = arm.link_pose(arm.tcp_link)
    np.testing.assert_allclose(tcp[:3, 3], flange[:3, 3] + 0.1334 * flange[:3, 2], atol=1e-6)
    assert {arm.link_index[n] for n in JAW.link_names()} < arm.hand_links
    positions = arm.gripper.joint_angles()
    np.testing.assert_allclose(positions, 0.04)  # held open
    pb.removeBody(arm.body, physicsClientId=client)


@pytest.mark.slow
def test_its_data_records_the_hand_and_training_refuses_it_for_another_hand(tmp_path):
    from simulators.grasping.data.generate import generate_dataset
    from simulators.grasping.data.shards import DatasetConfig
    from simulators.grasping.model.training import TrainOptions, train_model
    from simulators.grasping.simulator import GraspSimulator

    config = DatasetConfig(
        object_set="train", num_scenes=2, grasps_per_scene=4, scenes_per_shard=2,
        trial_version=trial_version(hand="parallel_jaw"),
    )  # fmt: skip
    assert config.hand == "parallel_jaw" and DatasetConfig().hand == "robotiq_3f"
    with GraspSimulator("train", hand="parallel_jaw") as sim:
        generate_dataset(tmp_path / "jaw", config, show_progress=False, simulator=sim)
    options = TrainOptions(ensemble=1, epochs=1, scenes_per_batch=2)
    with pytest.raises(ValueError, match="hand 'parallel_jaw'.*--hand parallel_jaw"):
        train_model(tmp_path / "jaw", tmp_path / "m", options, show_progress=False)
    with GraspSimulator("train") as robotiq, pytest.raises(ValueError, match="mix two trials"):
        generate_dataset(tmp_path / "mixed", config, show_progress=False, simulator=robotiq)


@pytest.mark.slow
def test_the_ur5_cell_executes_a_parallel_jaw_grasp_end_to_end():
    from simulators.grasping.baselines import geometric_grasp
    from simulators.grasping.simulator import GraspSimulator

    with GraspSimulator("test", arm="ur5", hand="parallel_jaw") as sim:
        scene = sim.sample_scene(0)
        outcome = sim.simulate(geometric_grasp(scene.volume, hand=sim.hand), scene)
        assert outcome.reason == "success"  # reached, planned, executed, lifted and held
        report = sim.cell.last
        assert report.plan.success and report.tracking_error < 0.01
