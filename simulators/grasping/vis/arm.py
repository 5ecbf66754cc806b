"""Pictures of the UR5 cell: one grasp executed by the arm, home -> pre-grasp -> grasp -> lift.

``arm_frames`` runs grasp h through ``GraspSimulator(arm="ur5")``'s cell and renders the arm's
client (arm, hand, table and object; pybullet's TinyRenderer, CPU) at chosen instants: home,
along the planned path, at the pre-grasp, with the hand closed at h, and at the end of the
lift. The grasp itself runs in the simulator's client with the floating hand; for the last two
pictures its state (the hand's TCP pose, its joints and the object's pose) is copied
onto the arm, whose joints follow by IK from the approach and lift configurations.
``render_arm_strip`` lays the frames out in a PNG (two rows), ``render_arm_gif`` writes them as a
GIF.

From the shell::

    python -m simulators.grasping.vis.arm --seed 1 --out docs/img/arm_grasp.png \
        --gif docs/img/arm_grasp.gif --views docs/img/arm_views.png
    python -m simulators.grasping.vis.arm --hand parallel_jaw --object-set test --seed 0 \
        --out docs/img/arm_grasp_parallel_jaw.png
"""

from __future__ import annotations

import os

import numpy as np
import pybullet as pb

from simulators.grasping.hand.frames import xyzw_to_wxyz
from simulators.grasping.hand.trial import Outcome
from simulators.grasping.robot.joint_paths import time_parameterise
from simulators.grasping.simulator import GraspSimulator, Scene, check_grasps
from simulators.grasping.vis.render import render_rgb

__all__ = ["arm_frames", "render_arm_strip", "render_arm_gif", "render_camera_trajectory", "main"]

_EYE = np.array([0.75, -1.25, 0.95])
_TARGET = np.array([-0.12, 0.0, 0.3])


def _mirror(sim: GraspSimulator, q_seed: np.ndarray) -> None:
    """Copy the floating hand's TCP pose, joints and the object's pose onto the arm."""
    cell, trial = sim.cell, sim.trial
    c = sim.client
    pos, orn = pb.getBasePositionAndOrientation(trial.hand, physicsClientId=c)
    R = np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
    tcp = np.asarray(pos) + R @ trial.tcp_offset
    q = cell.arm.ik_near(tcp, xyzw_to_wxyz(orn), q_seed)
    cell.arm.set_joints(q, open_hand=False)
    moving = set(trial.model.joint_names())
    for j in range(pb.getNumJoints(trial.hand, physicsClientId=c)):
        name = pb.getJointInfo(trial.hand, j, physicsClientId=c)[1].decode()
        if name in cell.arm.link_index and name in moving:
            angle = pb.getJointState(trial.hand, j, physicsClientId=c)[0]
            pb.resetJointState(
                cell.arm.body, cell.arm.link_index[name], angle, physicsClientId=cell.client
            )
    opos, oorn = pb.getBasePositionAndOrientation(trial.obj, physicsClientId=c)
    pb.resetBasePositionAndOrientation(
        cell.world.object_id, opos, oorn, physicsClientId=cell.client
    )


def arm_frames(
    sim: GraspSimulator, scene: Scene, h, path_frames: int = 2, width: int = 400, height: int = 300
) -> tuple[list[tuple[str, np.ndarray]], Outcome]:
    """Run grasp h (7,) through the arm and render it.

    Args:
        sim: a ``GraspSimulator(arm="ur5")``.
        scene: the scene.
        h: the grasp.
        path_frames: pictures taken along the path between home and the pre-grasp.
        width, height: image size (pixels).

    Returns:
        ([(label, RGB image (H, W, 3) uint8), ...], the grasp's outcome).
    """
    cell = sim.cell
    if cell is None:
        raise ValueError("arm_frames needs GraspSimulator(arm='ur5')")
    row = check_grasps(h)[0]
    sim.world(scene.latent)
    cell.set_scene(scene.latent, scene.fine_volume)

    def shot() -> np.ndarray:
        return render_rgb(cell.client, _EYE, _TARGET, width, height, fov=50.0)

    cell.reset()
    frames = [("home", shot())]
    grasp_frames: list[tuple[str, np.ndarray]] = []
    reach = cell.reachable(row)

    def observe(stage: str) -> None:
        _mirror(sim, reach.waypoints[cell.config.approach_steps - 1])
        grasp_frames.append(("grasp (closed at h)", shot()))

    outcome = sim.cell.run(row, scene.latent.tau, park=False, observe=observe)
    report = cell.last
    if report.plan is not None and report.plan.success:
        traj = time_parameterise(report.plan.path, cell.config.robot.velocity_limits)
        for k in range(1, path_frames + 1):
            i = int(k * (len(traj.q) - 1) / (path_frames + 1))
            cell.arm.set_joints(traj.q[i])
            frames.append((f"path t = {traj.t[i]:.1f} s", shot()))
        cell.arm.set_joints(traj.q[-1])
        frames.append(("pre-grasp", shot()))
    frames += grasp_frames
    if outcome.reason not in ("unreachable", "no_path", "arm_collision"):
        _mirror(sim, reach.waypoints[-1])
        frames.append((f"lifted: {outcome.reason}", shot()))
    sim.trial.park()
    cell.reset()
    return frames, outcome


def render_arm_strip(
    sim: GraspSimulator, scene: Scene, h, path: str | os.PathLike, **kwargs
) -> Outcome:
    """Write the frames of ``arm_frames`` side by side as a PNG; returns the outcome."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    frames, outcome = arm_frames(sim, scene, h, **kwargs)
    h_img, w_img = frames[0][1].shape[:2]
    cols = int(np.ceil(len(frames) / 2))
    fig, axes = plt.subplots(
        2, cols, figsize=(cols * w_img / 100, 2 * (h_img / 100 + 0.3)), dpi=100
    )
    axes = np.atleast_1d(axes).ravel()
    for ax in axes:
        ax.set_axis_off()
    for ax, (label, image) in zip(axes, frames, strict=False):
        ax.imshow(image)
        ax.set_title(label, fontsize=9)
    fig.suptitle(f"{scene.latent.object_name}: UR5 grasp -> {outcome.reason}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return outcome


def render_arm_gif(
    sim: GraspSimulator, scene: Scene, h, path: str | os.PathLike, seconds_per_frame: float = 0.6
) -> Outcome:
    """Write the frames of ``arm_frames`` (six along the path) as a looping GIF."""
    from PIL import Image

    frames, outcome = arm_frames(sim, scene, h, path_frames=6, width=320, height=240)
    images = [Image.fromarray(image) for _, image in frames]
    images[0].save(
        path,
        save_all=True,
        append_images=images[1:],
        duration=int(1000 * seconds_per_frame),
        loop=0,
    )
    return outcome


def render_camera_trajectory(
    sim: GraspSimulator, scene: Scene, path: str | os.PathLike, width: int = 320, height: int = 240
) -> np.ndarray:
    """A PNG of the arm at each configuration of its camera trajectory (``robot.views``),
    above the depth image its camera takes there (noise-free); returns the extrinsics
    (K, 4, 4)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from simulators.grasping.perception.depth import render_depths

    cell = sim.cell
    if cell is None:
        raise ValueError("render_camera_trajectory needs GraspSimulator(arm='ur5')")
    world = sim.world(scene.latent)
    cell.set_scene(scene.latent, scene.fine_volume)
    configurations = cell.camera_configurations()
    extrinsics = cell.camera_extrinsics()
    depths = render_depths(
        sim.config.intrinsics,
        list(extrinsics),
        meshes=world.meshes(),
        client_id=sim.client,
        renderer=sim.config.renderer,
    )
    k = len(configurations)
    fig, axes = plt.subplots(2, k, figsize=(k * 2.2, 4.0), dpi=100)
    for i, q in enumerate(configurations):
        cell.arm.set_joints(q)
        axes[0, i].imshow(render_rgb(cell.client, _EYE, _TARGET, width, height, fov=50.0))
        axes[0, i].set_title(f"view {i + 1}", fontsize=9)
        axes[1, i].imshow(depths[i], cmap="viridis")
        for ax in axes[:, i]:
            ax.set_axis_off()
    cell.reset()
    fig.suptitle(
        "the flange camera's trajectory: arm configurations and their depth images", fontsize=10
    )
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return extrinsics


def main(argv: list[str] | None = None) -> Outcome:
    """Command line: the first prior draw of a scene that the arm grasps successfully (or the
    last one tried), as a PNG strip (and a GIF with ``--gif``)."""
    import argparse

    import torch

    parser = argparse.ArgumentParser(description="PNG strip of a grasp executed by the UR5")
    parser.add_argument("--object-set", default="train")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--grasps", type=int, default=40)
    parser.add_argument("--out", default="arm_grasp.png")
    parser.add_argument("--gif", default=None)
    parser.add_argument("--views", default=None, help="PNG of the camera trajectory")
    parser.add_argument("--hand", default="robotiq_3f", help="the hand on the flange")
    args = parser.parse_args(argv)
    torch.manual_seed(args.seed)
    with GraspSimulator(args.object_set, arm="ur5", hand=args.hand) as sim:
        scene = sim.sample_scene(args.seed)
        hs = check_grasps(sim.prior(scene).sample((args.grasps,)))
        h = hs[-1]
        for row in hs:
            if sim.simulate(row, scene).success:
                h = row
                break
        outcome = render_arm_strip(sim, scene, h, args.out)
        if args.gif:
            render_arm_gif(sim, scene, h, args.gif)
        if args.views:
            render_camera_trajectory(sim, scene, args.views)
    print(f"{args.out}: {scene.latent.object_name}, {outcome.reason}")
    return outcome


if __name__ == "__main__":
    main()
