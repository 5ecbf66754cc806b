"""Collision checking against V and the table, path planning and time parameterisation."""

import numpy as np
import pybullet as pb
import pytest

from simulators.grasping.hand.frames import top_down_quaternion
from simulators.grasping.hand.model import HandGeometry
from simulators.grasping.robot.collision import ArmCollisionChecker, VoxelObstacles
from simulators.grasping.robot.joint_paths import PathPlannerConfig, plan_path, time_parameterise
from simulators.grasping.robot.kinematics import UR5Arm

SIZE, ORIGIN, N = 0.30, np.array([-0.15, -0.15, 0.0]), 120


def _wall_grid(half_x=0.02, top=0.30) -> np.ndarray:
    """A TSDF-like grid with a wall across the workspace (negative inside)."""
    c = (np.arange(N) + 0.5) * SIZE / N
    X, Y, Z = np.meshgrid(c - 0.15, c - 0.15, c, indexing="ij")
    grid = np.ones((N, N, N), np.float32)
    grid[(np.abs(X) < half_x) & (Z < top)] = -1.0
    return grid


@pytest.fixture(scope="module")
def arm():
    client = pb.connect(pb.DIRECT)
    yield UR5Arm(client, hand=HandGeometry())
    pb.disconnect(client)


@pytest.fixture(scope="module")
def checker(arm):
    checker = ArmCollisionChecker(arm)
    checker.set_obstacles(VoxelObstacles(_wall_grid(), SIZE, ORIGIN))
    return checker


@pytest.fixture(scope="module")
def goal(arm):
    """The arm beyond the wall, seen from home: the straight joint path crosses the wall."""
    result = arm.ik(np.array([0.15, 0.0, 0.1]), top_down_quaternion(), seed=0)
    assert result.success
    return result.q


def _box_distance(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Distances (P, M) from points (P, 3) to axis-aligned boxes [lo, hi] (M, 3)."""
    gap = np.maximum(0.0, np.maximum(lo[None] - p[:, None], p[:, None] - hi[None]))
    return np.linalg.norm(gap, axis=2)


def test_voxel_clearance_is_a_tight_lower_bound():
    grid = np.ones((20, 20, 20), np.float32)
    grid[8:12, 5:9, 6:10] = -0.5
    obstacles = VoxelObstacles(grid, 0.2, (0.0, 0.0, 0.0), min_height=0.0)
    voxel = 0.01
    # The column under the box is filled (the conservative reading of V).
    assert obstacles.occupied[8:12, 5:9, :10].all() and obstacles.occupied.sum() == 4 * 4 * 10
    lo = np.argwhere(obstacles.occupied) * voxel
    points = np.random.default_rng(0).uniform(-0.1, 0.3, (400, 3))
    true = _box_distance(points, lo, lo + voxel).min(axis=1)
    bound = obstacles.clearance(points)
    assert np.all(bound <= true + 1e-9)  # a lower bound everywhere
    inside = np.all((points >= 0.0) & (points <= 0.2), axis=1)
    assert inside.sum() > 30  # and tight inside the grid
    assert np.all(bound[inside] >= true[inside] - 2 * np.sqrt(3) * voxel - 1e-9)


def test_spheres_contain_every_collision_shape(arm, checker):
    """Points sampled inside the arm's boxes and cylinders lie inside a sphere of their link."""
    spheres = checker.spheres
    centres = spheres.centres(arm.home)
    arm.set_joints(arm.home)
    rng = np.random.default_rng(1)
    c = arm.client
    for link in range(-1, pb.getNumJoints(arm.body, physicsClientId=c)):
        if link == -1:
            pos, orn = pb.getBasePositionAndOrientation(arm.body, physicsClientId=c)
        else:
            pos, orn = pb.getLinkState(
                arm.body, link, computeForwardKinematics=True, physicsClientId=c
            )[:2]
        R_link = np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
        mine = spheres.links == link
        for shape in pb.getCollisionShapeData(arm.body, link, physicsClientId=c):
            kind, dims = shape[2], np.asarray(shape[3])
            if kind == pb.GEOM_BOX:
                local = rng.uniform(-0.5, 0.5, (60, 3)) * dims
            else:
                length, radius = dims[0], dims[1]
                r = radius * np.sqrt(rng.uniform(0, 1, 60))
                t = rng.uniform(0, 2 * np.pi, 60)
                local = np.stack(
                    [r * np.cos(t), r * np.sin(t), rng.uniform(-0.5, 0.5, 60) * length], 1
                )
            R = np.array(pb.getMatrixFromQuaternion(shape[6])).reshape(3, 3)
            world = (local @ R.T + shape[5]) @ R_link.T + pos
            d = np.linalg.norm(world[:, None] - centres[None, mine], axis=2) - spheres.radii[mine]
            assert np.all(d.min(axis=1) <= 1e-9), f"link {link} leaves its spheres"


def test_home_is_valid_and_table_and_self_collisions_are_caught(arm, checker):
    assert checker.valid(arm.home)
    low = arm.ik(np.array([-0.1, 0.0, -0.05]), top_down_quaternion(), seed=0)
    assert low.success and not checker.valid(low.q)  # the fingers under the table top
    assert checker.arm_table_clearance(low.q) > 0.0  # ... but not the arm's links
    folded = arm.home.copy()
    folded[2] = 2.9  # the elbow folds the forearm back onto the upper arm and base
    assert checker.clearances(folded)[2] < 0 or not checker.valid(folded)


def test_planned_path_is_collision_free_at_every_interpolated_configuration(arm, checker, goal):
    cfg = PathPlannerConfig()
    assert not checker.segment_valid(arm.home, goal, cfg.resolution)  # the wall is in the way
    result = plan_path(checker, arm.home, goal, cfg, seed=0)
    assert result.success and result.reason == "ok"
    path = result.path
    assert np.array_equal(path[0], arm.home) and np.array_equal(path[-1], goal)
    fine = cfg.resolution / 4
    for a, b in zip(path[:-1], path[1:], strict=True):
        n = int(np.ceil(np.linalg.norm(b - a) / fine))
        qs = a + np.linspace(0, 1, n + 1)[:, None] * (b - a)
        # The true geometry (no margins) at 4x the planner's resolution: clear everywhere.
        assert np.all(checker.clearances(qs, margins=False) > 0.0)


def test_planning_is_reproducible_from_its_seed(arm, checker, goal):
    a = plan_path(checker, arm.home, goal, seed=5)
    b = plan_path(checker, arm.home, goal, seed=5)
    assert a.success and np.array_equal(a.path, b.path)


def test_pybullet_planning_backend_plans_too(arm, checker, goal):
    result = plan_path(
        checker, arm.home, goal, PathPlannerConfig(backend="pybullet_planning"), seed=0
    )
    assert result.success
    for a, b in zip(result.path[:-1], result.path[1:], strict=True):
        assert checker.segment_valid(a, b, 0.01)


def test_goal_inside_an_obstacle_and_a_spent_budget_give_no_path(arm, checker, goal):
    inside = arm.ik(np.array([0.0, 0.0, 0.15]), top_down_quaternion(), seed=0)
    assert inside.success
    result = plan_path(checker, arm.home, inside.q)
    assert not result.success and result.reason == "invalid_goal"
    starved = plan_path(checker, arm.home, goal, PathPlannerConfig(max_checks=40), seed=0)
    assert not starved.success and starved.reason == "no_path"
    with pytest.raises(ValueError, match="backend"):
        PathPlannerConfig(backend="chomp")


def test_trajectory_stays_within_the_velocity_limits(arm):
    path = np.stack([arm.home, arm.home + 0.8, arm.home + np.array([0.8, -0.5, 0.3, 0, 0, 1.2])])
    cfg = PathPlannerConfig()
    vmax = np.full(6, np.pi)
    traj = time_parameterise(path, vmax, cfg)
    assert np.allclose(traj.q[0], path[0]) and np.allclose(traj.q[-1], path[-1])
    assert np.all(np.abs(traj.qd) <= cfg.speed_scale * vmax + 1e-9)
    finite = np.abs(np.diff(traj.q, axis=0)) / np.diff(traj.t)[:, None]
    assert np.all(finite <= cfg.speed_scale * vmax * (1 + 1e-6))
    # The waypoint in the middle is passed through (the arm stops there).
    assert np.min(np.linalg.norm(traj.q - path[1], axis=1)) < 1e-9
    assert traj.duration > 0.8 / (cfg.speed_scale * np.pi)
