"""Grasps executed through the whole UR5 chain: GraspSimulator(arm="ur5")."""

import numpy as np
import pybullet as pb
import pytest

from simulators.grasping.hand.frames import top_down_quaternion
from simulators.grasping.hand.trial import REASONS
from simulators.grasping.robot.joint_paths import time_parameterise
from simulators.grasping.simulator import GraspSimulator, check_grasps


@pytest.fixture(scope="module")
def sim():
    with GraspSimulator("train", arm="ur5") as s:
        yield s


@pytest.fixture(scope="module")
def scene(sim):
    return sim.sample_scene(seed=4)


@pytest.fixture(scope="module")
def grasps(sim, scene):
    import torch

    torch.manual_seed(3)
    return check_grasps(sim.prior(scene).sample((6,)))


def test_unknown_arm_is_refused():
    with pytest.raises(ValueError, match="arm"):
        GraspSimulator("train", arm="ur10")


def test_a_grasp_one_metre_outside_the_workspace_is_unreachable(sim, scene):
    h = np.r_[1.3, 0.0, 0.1, top_down_quaternion()]
    outcome = sim.simulate(h, scene)
    assert outcome.reason == "unreachable" and not outcome.success
    assert sim.cell.last.reach.q_pregrasp is None


def test_a_pregrasp_inside_the_object_gives_no_path_or_collision(sim, scene):
    from scipy.ndimage import distance_transform_edt

    cell = sim.cell
    cell.set_scene(scene.latent, scene.fine_volume)
    obstacles = cell.checker.obstacles
    deep = np.unravel_index(
        np.argmax(distance_transform_edt(obstacles.occupied)), obstacles.occupied.shape
    )
    inside = obstacles.origin + (np.array(deep) + 0.5) * obstacles.voxel  # deepest in V's object
    d = sim.config.trial.pregrasp_distance
    reasons = []
    for yaw in (0.0, 0.7, 1.5):
        q = top_down_quaternion(yaw)  # approach a = -z: the pre-grasp h - d a is inside
        h = np.r_[inside + d * np.array([0.0, 0.0, -1.0]), q]
        reasons.append(sim.simulate(h, scene).reason)
        plan = cell.last.plan
        assert plan is None or plan.reason == "invalid_goal"
    assert set(reasons) <= {"no_path", "collision"}, reasons
    assert "no_path" in reasons


def test_reachable_gives_the_approach_and_lift_within_the_ik_bounds(sim, scene, grasps):
    cell = sim.cell
    cell.set_scene(scene.latent, scene.fine_volume)
    reach = [cell.reachable(h) for h in grasps]
    ok = [r for r in reach if r.success]
    assert ok, "no prior grasp of this scene is reachable"
    cfg = cell.config
    for r in ok:
        assert r.waypoints.shape == (cfg.approach_steps + cfg.lift_steps, 6)
        assert r.position_error <= 1e-3 and r.angle_error <= np.deg2rad(1.0)
        steps = np.abs(np.diff(np.vstack([r.q_pregrasp, r.waypoints]), axis=0))
        assert steps.max() <= cfg.max_joint_step


def test_same_grasp_same_outcome_and_hand_outcome_when_the_arm_gets_there(sim, scene, grasps):
    first = sim.simulate_many(grasps, scene)
    paths = []
    for h, outcome in zip(grasps, first, strict=True):
        assert sim.simulate(h, scene).reason == outcome.reason
        last = sim.cell.last
        paths.append(None if last.plan is None else last.plan.path)
    assert all(o.reason in REASONS for o in first)
    with GraspSimulator("train") as hand_only:
        floating = hand_only.simulate_many(grasps, scene)
    arm_reasons = ("unreachable", "no_path", "arm_collision")
    got_there = [i for i, o in enumerate(first) if o.reason not in arm_reasons]
    assert got_there, [o.reason for o in first]
    for i in got_there:  # the grasp itself is the floating hand's trial
        assert first[i].reason == floating[i].reason
    # A fresh simulator plans the same paths.
    with GraspSimulator("train", arm="ur5") as again:
        for h, path, outcome in zip(grasps, paths, first, strict=True):
            assert again.simulate(h, scene).reason == outcome.reason
            last = again.cell.last
            assert (path is None) == (last.plan is None)
            if path is not None:
                assert np.array_equal(path, last.plan.path)


def test_execution_tracks_the_plan_and_stops_at_contact(sim, scene, grasps):
    cell = sim.cell
    cell.set_scene(scene.latent, scene.fine_volume)
    reach = next(r for r in (cell.reachable(h) for h in grasps) if r.success)
    plan = cell.plan(reach, grasps[0])
    assert plan.success
    traj = time_parameterise(plan.path, cell.config.robot.velocity_limits, cell.config.planner)
    cell.reset()
    clear, error = cell.execute(traj)
    assert clear and error < 5e-3
    # An obstacle V does not know about, on the way: the execution reports the contact.
    cell.reset()
    mid = cell.arm.tcp_pose(traj.q[len(traj.q) // 2])[:3, 3]
    cell.arm.set_joints(cell.arm.home)
    box = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[0.06] * 3, physicsClientId=cell.client)
    body = pb.createMultiBody(0.0, box, basePosition=list(mid), physicsClientId=cell.client)
    try:
        clear, _ = cell.execute(traj)
        assert not clear
    finally:
        pb.removeBody(body, physicsClientId=cell.client)


def test_frames_of_an_executed_grasp(sim, scene, grasps):
    from simulators.grasping.vis.arm import arm_frames

    h = next(h for h in grasps if sim.cell.reachable(h).success)
    expected = sim.simulate(h, scene).reason
    frames, outcome = arm_frames(sim, scene, h, path_frames=1, width=64, height=48)
    assert outcome.reason == expected
    labels = [label for label, _ in frames]
    assert labels[0] == "home" and all(img.shape == (48, 64, 3) for _, img in frames)
    if expected not in ("no_path", "arm_collision"):
        assert "pre-grasp" in labels
    # The arm is drawn: home and pre-grasp pictures differ.
    if "pre-grasp" in labels:
        assert np.abs(frames[0][1].astype(int) - frames[labels.index("pre-grasp")][1]).sum() > 0


def test_feasibility_agrees_with_the_executed_grasp(sim, scene, grasps):
    outcomes = sim.simulate_many(grasps, scene)
    for h, outcome in zip(grasps, outcomes, strict=True):
        verdict = sim.cell.feasibility(h)
        if outcome.reason in ("unreachable", "no_path"):
            assert verdict == outcome.reason
        else:
            assert verdict == "ok"


def test_an_approach_that_runs_the_arm_into_the_table_has_no_path(sim):
    from simulators.grasping.robot.cell import Reach

    cell = sim.cell
    home = cell.arm.home
    down = home.copy()
    down[1] = 0.6  # the upper arm swung below the table top
    assert cell.checker.arm_table_clearance(down) < 0.0
    assert cell.checker.arm_table_clearance(home) > 0.0
    assert not cell.approach_clear(Reach(home, np.stack([home, down]), 0.0, 0.0, 0.0))
    assert cell.approach_clear(Reach(home, home[None], 0.0, 0.0, 0.0))
