"""Pictures of a grasp: the scene with the hand when it has closed and where the
trial left it, as a PNG.

``render_grasp`` runs one trial of the grasp h in the scene's world and renders RGB images with
pybullet's TinyRenderer (CPU, no display): once the hand has closed, before the lift (when
the trial gets that far), and at the end of the trial, after the hold for a success, from two
virtual cameras looking at the object (across the approach axis, and from the object's side of
the hand); a collision shows the hand where the approach stopped. matplotlib (Agg backend)
lays them out with the outcome in the title and writes the PNG.

From the shell (a training scene and the first successful grasp among prior samples)::

    python -m simulators.grasping.vis --seed 4 --out grasp.png
"""

from __future__ import annotations

import os

import numpy as np

from sbi_manifold.rotations import quaternion_to_matrix
from simulators.grasping.hand.trial import Outcome
from simulators.grasping.simulator import GraspSimulator, Scene, check_grasps
from simulators.grasping.vis.arm import render_arm_strip
from simulators.grasping.vis.render import render_rgb

__all__ = ["render_grasp", "main"]


def _view_directions(q: np.ndarray) -> list[np.ndarray]:
    """Two horizontal unit directions (2,) to look from: across the approach axis, and from
    the object's side of the hand (so that the hand does not hide its grip)."""
    R = quaternion_to_matrix(q)
    a = R[:2, 2]
    if np.linalg.norm(a) > 0.3:  # a side or tilted approach
        front = a / np.linalg.norm(a)
        return [np.array([-front[1], front[0]]), front]
    y = R[:2, 1] if np.linalg.norm(R[:2, 1]) > 1e-6 else np.array([0.0, 1.0])
    y = y / np.linalg.norm(y)  # top-down: look along the TCP y axis and along the x axis
    return [y, np.array([y[1], -y[0]])]


def render_grasp(
    sim: GraspSimulator,
    scene: Scene,
    h,
    path: str | os.PathLike,
    width: int = 480,
    height: int = 360,
    distance: float = 0.7,
) -> Outcome:
    """Run grasp ``h`` in ``scene`` and write a PNG of the result (with the arm, when ``sim``
    has one: ``vis.arm.render_arm_strip``).

    Args:
        sim: the simulator (its world is switched to ``scene``).
        scene: the scene.
        h: grasp (x, y, z, qw, qx, qy, qz), shape (7,).
        path: output PNG file.
        width, height: size of each of the two views in pixels.
        distance: camera distance from the object (m).

    Returns:
        the trial's ``Outcome`` (also printed in the picture's title).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    arr = check_grasps(h)
    if arr.shape[0] != 1:
        raise ValueError(f"render_grasp takes one grasp of shape (7,), got {arr.shape[0]}")
    if getattr(sim, "cell", None) is not None:  # the arm executes it: the whole cell, in frames
        return render_arm_strip(sim, scene, arr[0], path)
    world = sim.world(scene.latent)
    target = np.asarray(world.object_pose()[0], dtype=float) + np.array([0.0, 0.0, 0.03])
    directions = _view_directions(arr[0, 3:])
    eyes = [target + distance * np.r_[0.8 * d, 0.6] for d in directions]
    closed: list[np.ndarray] = []

    def at_grasp(stage: str) -> None:
        closed.append(render_rgb(sim.client, eyes[0], target, width, height))

    outcome = sim.trial.run(arr[0, :3], arr[0, 3:], scene.latent.tau, park=False, observe=at_grasp)
    lifted = np.array([0.0, 0.0, sim.config.trial.lift_height]) if closed else 0.0
    final = [render_rgb(sim.client, e + lifted, target + lifted, width, height) for e in eyes]
    sim.trial.park()
    images = closed + final
    titles = (["hand closed, before the lift"] if closed else []) + [
        "end of the trial" + (" (after the hold)" if outcome.success else ""),
        "end of the trial, second view",
    ]
    fig, axes = plt.subplots(
        1, len(images), figsize=(len(images) * width / 100, height / 100 + 0.7), dpi=100
    )
    for ax, image, title in zip(axes, images, titles, strict=True):
        ax.imshow(image)
        ax.set_title(title, fontsize=8)
        ax.set_axis_off()
    q = np.round(arr[0, 3:], 3).tolist()
    fig.suptitle(
        f"{scene.latent.object_name}  h = ({', '.join(f'{v:.3f}' for v in arr[0, :3])}"
        f"; q = {q})  ->  {outcome.reason}",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return outcome


def main(argv: list[str] | None = None) -> Outcome:
    """Command line: render a scene with the first successful grasp of ``--grasps`` prior
    samples (or the last one tried if none succeeds)."""
    import argparse

    import torch

    parser = argparse.ArgumentParser(description="PNG of a grasp in a simulated scene")
    parser.add_argument("--object-set", default="train")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--grasps", type=int, default=200)
    parser.add_argument("--out", default="grasp.png")
    args = parser.parse_args(argv)
    torch.manual_seed(args.seed)
    with GraspSimulator(args.object_set) as sim:
        scene = sim.sample_scene(args.seed)
        hs = sim.prior(scene).sample((args.grasps,)).double().numpy()
        outcomes = sim.simulate_many(hs, scene)
        wins = [i for i, o in enumerate(outcomes) if o.success]
        h = hs[wins[0] if wins else -1]
        outcome = render_grasp(sim, scene, h, args.out)
    print(f"{args.out}: {scene.latent.object_name}, {outcome.reason}")
    return outcome
