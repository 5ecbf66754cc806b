"""The hand model: URDF kinematics and limits, TCP frame, controller behaviour."""

import xml.etree.ElementTree as ET

import numpy as np
import pybullet as pb
import pytest

from sbi_manifold.rotations import quaternion_to_matrix
from simulators.grasping.hand.clearance import open_hand_boxes
from simulators.grasping.hand.controller import (
    MODES,
    ControllerConfig,
    HandController,
    joint_torque_limits,
)
from simulators.grasping.hand.frames import APPROACH_AXIS, top_down_quaternion
from simulators.grasping.hand.model import FINGERS, HandGeometry, hand_urdf, write_hand_urdf
from simulators.grasping.hand.robotiq import Robotiq3F

LIMITS = {"joint_1": (0.0495, 1.2218), "joint_2": (0.0, 1.5708), "joint_3": (-1.2217, -0.0523)}


@pytest.fixture
def client():
    c = pb.connect(pb.DIRECT)
    yield c
    pb.disconnect(physicsClientId=c)


def _load(client):
    return pb.loadURDF(
        write_hand_urdf(), (0, 0, 1), flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=client
    )


def test_urdf_has_eleven_revolute_joints_with_the_published_limits():
    root = ET.fromstring(hand_urdf())
    revolute = {j.get("name"): j for j in root.iter("joint") if j.get("type") == "revolute"}
    assert len(revolute) == 11
    for finger in FINGERS:
        for k in (1, 2, 3):
            limit = revolute[f"{finger}_joint_{k}"].find("limit")
            assert (float(limit.get("lower")), float(limit.get("upper"))) == LIMITS[f"joint_{k}"]
    for finger in ("finger_1", "finger_2"):
        limit = revolute[f"palm_{finger}_joint"].find("limit")
        assert float(limit.get("lower")) == pytest.approx(-0.19)
        assert float(limit.get("upper")) == pytest.approx(0.19)
    assert "palm_finger_middle_joint" not in revolute  # the middle finger has no scissor joint
    for link in root.iter("link"):  # primitive collision shapes only, with masses
        assert link.find("collision/geometry/box") is not None
        assert float(link.find("inertial/mass").get("value")) > 0


def test_masses_follow_the_real_hand(client):
    hand = _load(client)
    assert pb.getDynamicsInfo(hand, -1, physicsClientId=client)[0] == pytest.approx(1.3)
    total = sum(
        pb.getDynamicsInfo(hand, j, physicsClientId=client)[0]
        for j in range(pb.getNumJoints(hand, physicsClientId=client))
    )
    assert total == pytest.approx(3 * (0.05 + 0.15 + 0.15 + 0.05))


def test_pybullet_loads_the_joints(client):
    hand = _load(client)
    kinds = [
        pb.getJointInfo(hand, j, physicsClientId=client)[2]
        for j in range(pb.getNumJoints(hand, physicsClientId=client))
    ]
    assert kinds.count(pb.JOINT_REVOLUTE) == 11
    assert kinds.count(pb.JOINT_FIXED) == 1


def test_finger_layout_in_the_tcp_frame():
    g = HandGeometry()
    b1, b2, bm = (g.finger_base(f)[0] for f in FINGERS)
    assert b1[0] > 0 and b2[0] > 0 and bm[0] < 0  # fingers 1, 2 on +x, middle finger on -x
    assert np.linalg.norm(b1 - b2) == pytest.approx(0.072)
    assert b1[1] == -b2[1] and bm[1] == 0
    tcp = g.tcp_offset
    assert tcp[:2] == pytest.approx([0, 0]) and tcp[2] - b1[2] == pytest.approx(0.160)
    # the TCP sits at the open fingertips: they reach less than a centimetre beyond it
    reach = open_hand_boxes(Robotiq3F(g)).corners()[:, 2].max()
    assert 0.0 < reach < 0.01
    with pytest.raises(ValueError, match="finger"):
        g.finger_base("thumb")


def test_top_down_quaternion_points_the_approach_axis_down():
    for yaw in (0.0, 0.7, -2.0):
        q = top_down_quaternion(yaw)
        assert np.linalg.norm(q) == pytest.approx(1.0)
        R = quaternion_to_matrix(q)
        assert R @ APPROACH_AXIS == pytest.approx([0, 0, -1], abs=1e-12)
        assert R[:, 0] == pytest.approx([np.cos(yaw), np.sin(yaw), 0], abs=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)


def test_torque_mapping():
    t1, t2, t3 = joint_torque_limits(40.0)
    assert t1 == pytest.approx(2.0) and t2 < t1 and t3 < t2
    assert joint_torque_limits(35.0)[0] == pytest.approx(1.75)
    with pytest.raises(ValueError, match="mode"):
        ControllerConfig(mode="claw")


@pytest.mark.parametrize("mode", sorted(MODES))
def test_open_pose_per_mode(client, mode):
    hand = _load(client)
    ctrl = HandController(client, hand, ControllerConfig(mode=mode))
    ctrl.reset_open()
    angles = dict(zip(ctrl.revolute, ctrl.finger_angles(), strict=True))
    for j in ctrl.scissor_joints:
        assert angles[j] == pytest.approx(MODES[mode])
    j1, j2, j3 = ctrl.finger_joints["finger_middle"]
    assert (angles[j1], angles[j2], angles[j3]) == pytest.approx((0.0495, 0.0, -0.0523))


def test_fingers_close_in_sequence_in_free_space(client):
    """With nothing to touch, joint_1 closes first while joint_2/3 stay open, then they wrap."""
    hand = _load(client)
    pb.setGravity(0, 0, 0, physicsClientId=client)
    pb.createConstraint(
        hand, -1, -1, -1, pb.JOINT_FIXED, (0, 0, 0), (0, 0, 0), (0, 0, 1), physicsClientId=client
    )
    ctrl = HandController(client, hand)
    ctrl.reset_open()
    ctrl.start_closing(37.5)
    j1, j2, j3 = ctrl.finger_joints["finger_middle"]
    for _ in range(40):
        pb.stepSimulation(physicsClientId=client)
        ctrl.update(set(), 1)
    angles = dict(zip(ctrl.revolute, ctrl.finger_angles(), strict=True))
    assert angles[j1] > 0.0495 + 0.05
    assert angles[j2] == pytest.approx(0.0, abs=0.02)
    for _ in range(3000):
        pb.stepSimulation(physicsClientId=client)
        ctrl.update(set(), 1)
        if all(p == 3 for p in ctrl.phase.values()):
            break
    assert ctrl.done and ctrl.missed  # the proximal phalanges closed without touching anything
    angles = dict(zip(ctrl.revolute, ctrl.finger_angles(), strict=True))
    assert angles[j1] > 1.15 and angles[j2] > 1.4 and angles[j3] < -1.1


def test_scissor_mode_turns_fingers_1_and_2_towards_each_other(client):
    hand = _load(client)
    pb.setGravity(0, 0, 0, physicsClientId=client)
    pb.createConstraint(
        hand, -1, -1, -1, pb.JOINT_FIXED, (0, 0, 0), (0, 0, 0), (0, 0, 1), physicsClientId=client
    )
    ctrl = HandController(client, hand, ControllerConfig(mode="scissor"))
    ctrl.reset_open()
    ctrl.start_closing(37.5)
    for _ in range(240):
        pb.stepSimulation(physicsClientId=client)
    angles = dict(zip(ctrl.revolute, ctrl.finger_angles(), strict=True))
    assert all(angles[j] > 0.15 for j in ctrl.scissor_joints)  # from -0.19 towards +0.19
    j1, _, _ = ctrl.finger_joints["finger_middle"]
    assert angles[j1] == pytest.approx(0.0495, abs=0.01)  # the middle finger stays open
