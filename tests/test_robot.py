"""The UR5 model: URDF against the DH table, forward and inverse kinematics, hand-eye transform."""

import numpy as np
import pybullet as pb
import pytest

from simulators.grasping.hand.frames import top_down_quaternion, xyzw_to_wxyz
from simulators.grasping.hand.model import HandGeometry
from simulators.grasping.robot.kinematics import IKConfig, UR5Arm, rotation_angle
from simulators.grasping.robot.ur5 import (
    UR5Config,
    forward_kinematics,
    link_frames,
    ur5_urdf,
)


@pytest.fixture(scope="module")
def arm():
    client = pb.connect(pb.DIRECT)
    yield UR5Arm(client, hand=HandGeometry())
    pb.disconnect(client)


def _matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """(w, x, y, z) of a rotation matrix, through pybullet's Euler angles."""
    rpy = np.zeros(3)
    rpy[1] = np.arcsin(-np.clip(R[2, 0], -1, 1))
    rpy[0] = np.arctan2(R[2, 1], R[2, 2])
    rpy[2] = np.arctan2(R[1, 0], R[0, 0])
    return xyzw_to_wxyz(pb.getQuaternionFromEuler(list(rpy)))


def test_urdf_chain_is_the_dh_table(arm):
    cfg = UR5Config()
    tool = cfg.tool_length(HandGeometry())
    rng = np.random.default_rng(0)
    for q in rng.uniform(-np.pi, np.pi, (5, 6)):
        F = forward_kinematics(q, cfg)
        T = arm.tcp_pose(q)
        assert np.allclose(T[:3, :3], F[:3, :3], atol=1e-6)
        assert np.allclose(T[:3, 3], F[:3, 3] + tool * F[:3, 2], atol=1e-6)
        frames = link_frames(q, cfg)
        assert np.allclose(frames[7], F)
        for i in range(1, 7):
            assert np.allclose(arm.link_pose(arm.link_index[f"ur5_link_{i}"]), frames[i], atol=1e-6)


def test_link_frames_batch_like_single():
    q = np.random.default_rng(1).uniform(-3, 3, (4, 6))
    batch = link_frames(q)
    assert batch.shape == (4, 8, 4, 4)
    assert np.allclose(batch[2], link_frames(q[2]))


def test_ik_meets_the_bounds_on_random_reachable_poses(arm):
    """Poses made by FK of random configurations; IK must find one meeting 1 mm / 1 degree,
    checked with the DH forward kinematics (not pybullet's)."""
    cfg = UR5Config()
    tool = cfg.tool_length(HandGeometry())
    rng = np.random.default_rng(2)
    solved = 0
    for _ in range(8):
        q = arm.home + rng.uniform(-0.8, 0.8, 6)
        T = arm.tcp_pose(q)
        result = arm.ik(T[:3, 3], _matrix_to_quaternion(T[:3, :3]), seed=3)
        assert result.success
        F = forward_kinematics(result.q, cfg)
        position = F[:3, 3] + tool * F[:3, 2]
        assert np.linalg.norm(position - T[:3, 3]) <= 1e-3
        assert rotation_angle(F[:3, :3], T[:3, :3]) <= np.deg2rad(1.0)
        assert result.position_error <= 1e-3 and result.angle_error <= np.deg2rad(1.0)
        assert np.all(result.q >= arm.lower) and np.all(result.q <= arm.upper)
        solved += 1
    assert solved == 8


def test_ik_prefers_the_solution_nearest_home(arm):
    T = arm.tcp_pose(arm.home)
    result = arm.ik(T[:3, 3], _matrix_to_quaternion(T[:3, :3]), seed=0)
    assert result.success and np.allclose(result.q, arm.home, atol=1e-3)


def test_ik_of_a_pose_far_outside_the_workspace_is_unreachable(arm):
    result = arm.ik(np.array([1.5, 0.0, 0.2]), top_down_quaternion(), seed=0)
    assert not result.success and result.q is None and result.starts == IKConfig().restarts + 1


def test_ik_is_reproducible_from_its_seed(arm):
    x, q = np.array([0.05, -0.1, 0.25]), top_down_quaternion(0.4)
    a, b = arm.ik(x, q, seed=7), arm.ik(x, q, seed=7)
    assert a.success and np.array_equal(a.q, b.q)


def test_camera_is_bolted_to_the_flange(arm):
    cfg = UR5Config()
    q = arm.home + 0.3
    ext = arm.camera_extrinsic(q)
    T_wc = forward_kinematics(q, cfg) @ cfg.flange_to_camera()
    assert np.allclose(np.linalg.inv(ext), T_wc, atol=1e-6)
    # The camera looks along the approach axis.
    assert np.allclose(T_wc[:3, 2], arm.tcp_pose(q)[:3, 2], atol=1e-6)


def test_urdf_without_hand_keeps_the_tool_point():
    text = ur5_urdf(hand=None)
    assert "palm" not in text and 'link name="tcp"' in text
    with pytest.raises(ValueError, match="joint limits"):
        UR5Config(home=(7.0, 0, 0, 0, 0, 0))


def test_camera_trajectory_looks_at_the_workspace_from_reachable_clear_configurations(arm):
    from simulators.grasping.perception.camera import camera_centre
    from simulators.grasping.robot.collision import ArmCollisionChecker
    from simulators.grasping.robot.views import (
        ViewsConfig,
        camera_configurations,
        camera_extrinsics_along,
    )

    cfg = ViewsConfig()
    checker = ArmCollisionChecker(arm)
    qs = camera_configurations(arm, cfg, checker)
    assert qs.shape == (cfg.num_views, 6)
    extrinsics = camera_extrinsics_along(arm, qs)
    target = np.asarray(cfg.target)
    for q, ext in zip(qs, extrinsics, strict=True):
        assert checker.valid(q)
        eye = camera_centre(ext)
        assert abs(np.linalg.norm(eye - target) - cfg.radius) < 1e-3
        axis = ext[2, :3]  # the optical axis in the world
        assert np.linalg.norm(np.cross(axis, target - eye)) < 2e-3 and axis @ (target - eye) > 0
    with pytest.raises(ValueError, match="out of the arm's reach"):
        camera_configurations(arm, ViewsConfig(radius=0.6, theta=np.pi / 6, phi_range=(0.0, 1.0)))


def test_ik_puts_preferred_solutions_first(arm):
    """Elbow up and elbow down both reach this pose; the preference picks the posture."""
    x, q = np.array([0.0, 0.1, 0.2]), top_down_quaternion(0.3)
    plain = arm.ik(x, q, seed=1)
    assert plain.success
    flipped = arm.ik(x, q, seed=1, prefer=lambda s: np.sign(s[2]) != np.sign(plain.q[2]))
    assert flipped.success and np.sign(flipped.q[2]) != np.sign(plain.q[2])
    assert flipped.position_error <= 1e-3


def test_wrap_takes_the_whole_turn_nearest_the_reference_inside_the_limits(arm):
    """Against the definition, joint by joint over k in -3..3: the shifted angle nearest the
    reference among those inside the limits (the smallest k on a tie), the angle itself where
    none is, clipped to the limits."""
    rng = np.random.default_rng(5)
    for _ in range(200):
        q = rng.uniform(-12.0, 12.0, 6)
        ref = rng.uniform(arm.lower, arm.upper)
        expected = q.copy()
        for i in range(6):
            shifted = [q[i] + 2 * np.pi * k for k in range(-3, 4)]
            inside = [v for v in shifted if arm.lower[i] - 1e-9 <= v <= arm.upper[i] + 1e-9]
            if inside:
                expected[i] = min(inside, key=lambda v: abs(v - ref[i]))
        expected = np.clip(expected, arm.lower, arm.upper)
        assert np.array_equal(arm.wrap(q, ref), expected)
    assert np.array_equal(arm.wrap(arm.home), arm.home)
