"""Bad inputs to the arm (IK, the cell, collision checks, planning) raise a clear ValueError."""

from types import SimpleNamespace

import numpy as np
import pybullet as pb
import pytest

from sbi_manifold.rotations import matrix_to_quaternion
from simulators.grasping.robot.cell import ArmCell, ArmConfig
from simulators.grasping.robot.collision import VoxelObstacles
from simulators.grasping.robot.joint_paths import PathPlannerConfig, plan_path, time_parameterise
from simulators.grasping.robot.kinematics import UR5Arm, check_pose


@pytest.fixture(scope="module")
def arm():
    client = pb.connect(pb.DIRECT)
    yield UR5Arm(client, hand="robotiq_3f")
    pb.disconnect(client)


def _home_pose(arm):
    T = arm.tcp_pose(arm.home)
    return T[:3, 3], np.asarray(matrix_to_quaternion(T[:3, :3]))


def test_ik_refuses_a_non_unit_or_non_finite_target(arm):
    p, q = _home_pose(arm)
    assert arm.ik(p, q).success
    with pytest.raises(ValueError, match="not unit norm"):
        arm.ik(p, 0.99 * q)  # before: a silent "unreachable"
    with pytest.raises(ValueError, match="position must be 3 finite"):
        arm.ik(p * np.nan, q)
    with pytest.raises(ValueError, match="quaternion must be 4 finite"):
        arm.ik(p, q[:3])
    with pytest.raises(ValueError, match="q_seed"):
        arm.ik_near(p, q, arm.home[:5])


def test_check_pose_accepts_float32_unit_quaternions():
    q = np.array([0.5, 0.5, 0.5, 0.5], np.float32)
    check_pose(np.zeros(3, np.float32), q / np.linalg.norm(q))


@pytest.mark.parametrize(
    "h, match",
    [
        (np.zeros(6), "shape"),
        (np.array([0.0, 0.0, 0.1, 0.9, 0.0, 0.0, 0.0]), "not unit norm"),
        (np.array([np.nan, 0.0, 0.1, 1.0, 0.0, 0.0, 0.0]), "position"),
    ],
)
def test_the_cell_refuses_a_malformed_grasp(h, match):
    cell = SimpleNamespace(config=ArmConfig())  # the check comes before any use of the cell
    with pytest.raises(ValueError, match=match):
        ArmCell.reachable(cell, h)


def test_voxel_obstacles_refuse_nan_voxels_and_bad_geometry():
    grid = np.ones((4, 4, 4), np.float32)
    VoxelObstacles(grid, 0.3, (-0.15, -0.15, 0.0))
    bad = grid.copy()
    bad[1, 1, 1] = np.nan  # before: read as free space
    with pytest.raises(ValueError, match="NaN"):
        VoxelObstacles(bad, 0.3, (-0.15, -0.15, 0.0))
    with pytest.raises(ValueError, match="size"):
        VoxelObstacles(grid, 0.0, (-0.15, -0.15, 0.0))
    with pytest.raises(ValueError, match="origin"):
        VoxelObstacles(grid, 0.3, (0.0, 0.0))


@pytest.mark.parametrize("field", ["acceleration", "control_rate", "range", "resolution"])
@pytest.mark.parametrize("value", [0.0, -1.0, float("inf")])
def test_planner_config_refuses_non_positive_or_infinite_values(field, value):
    with pytest.raises(ValueError, match="PathPlannerConfig"):
        PathPlannerConfig(**{field: value})


def test_plan_path_and_time_parameterise_refuse_malformed_input():
    with pytest.raises(ValueError, match="q_start"):
        plan_path(SimpleNamespace(checks=0), np.full(6, np.nan), np.zeros(6))
    with pytest.raises(ValueError, match="q_goal"):
        plan_path(SimpleNamespace(checks=0), np.zeros(6), np.zeros(5))
    with pytest.raises(ValueError, match="path must be"):
        time_parameterise(np.zeros((0, 6)), np.ones(6))
    with pytest.raises(ValueError, match="velocity_limits"):
        time_parameterise(np.zeros((2, 6)), np.zeros(6))


def test_segment_valid_refuses_a_non_positive_resolution(arm):
    from simulators.grasping.robot.collision import ArmCollisionChecker

    checker = ArmCollisionChecker(arm)
    assert checker.segment_valid(arm.home, arm.home, 0.01)
    with pytest.raises(ValueError, match="resolution"):
        checker.segment_valid(arm.home, arm.home, 0.0)


@pytest.mark.parametrize(
    "changes, match",
    [
        (dict(num_views=0), "num_views must be an int >= 1"),
        (dict(num_views=2.5), "num_views must be an int >= 1"),
        (dict(radius=float("nan")), "radius must be finite"),
        (dict(target=(0.0, float("inf"), 0.1)), "must be finite numbers"),
        (dict(phi_range=(0.0,)), "phi_range \\(2\\)"),
    ],
)
def test_the_camera_trajectory_refuses_bad_settings(changes, match):
    from simulators.grasping.robot.views import ViewsConfig

    ViewsConfig(num_views=np.int64(3))  # numpy integers are counts too
    with pytest.raises(ValueError, match=f"ViewsConfig: .*{match}"):
        ViewsConfig(**changes)


@pytest.mark.parametrize(
    "changes, match",
    [
        (dict(velocity_limits=(np.pi,) * 5 + (float("nan"),)), "velocity limits must be finite"),
        (dict(base_position=(-0.4, float("nan"), 0.15)), "base_position must be 3 finite"),
    ],
)
def test_the_arm_refuses_non_finite_settings(changes, match):
    from simulators.grasping.robot.ur5 import UR5Config

    with pytest.raises(ValueError, match=f"UR5Config: {match}"):
        UR5Config(**changes)
