"""Regenerate every figure the documentation shows, from the project's own code, seeded.

Usage (from the repository root)::

    .venv/bin/python docs/make_figures.py              # all figures
    .venv/bin/python docs/make_figures.py grasp tsdf   # some of them

Figures (all under ``docs/img/``):

- ``direction``: img/direction_posterior.png, SIR samples of the tutorial's S^2 posterior over
  exact posterior draws (``sbi_manifold.plots.sphere_scatter``);
- ``rotation``: img/rotation_posterior.png, the SO(3) posterior as the images of the three axes
  (``sbi_manifold.plots.rotation_scatter``);
- ``coverage``: img/coverage.png, expected coverage of the NRE and BNRE posteriors
  (``sbi_manifold.plots.coverage_plot``);
- ``modes``: img/prior_modes.png, the 20 orientation modes of the grasp prior
  (``simulators.grasping.vis.plot_prior_modes``);
- ``grasp``: img/grasp_scene.png, a successful prior grasp in a training scene
  (``simulators.grasping.vis.render_grasp``);
- ``outcomes``: img/outcome_<reason>.png, one grasp of each outcome (success, slipped,
  no_contact, collision) in training scenes, drawn at the closing and at the end;
- ``depth``: img/depth_views.png, the noisy depth images of that scene;
- ``tsdf``: img/tsdf_slices.png, slices of its TSDF
  (``simulators.grasping.vis.plot_tsdf_slices``).

The first three train the estimators of ``docs/tutorials/manifold_inference.md`` by running that
page's code blocks (so the figures show exactly the tutorial's posteriors; about 30 s on two
cores); the grasp figures take a few seconds each.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import re
import sys
import warnings
from functools import cache
from pathlib import Path

import numpy as np
import torch

DOCS = Path(__file__).resolve().parent
IMG = DOCS / "img"
SCENE_SEED = 0  # the scene of the grasp-simulator tutorial
FIGURES = ("direction", "rotation", "coverage", "modes", "grasp", "outcomes", "depth", "tsdf")


@cache
def tutorial() -> dict:
    """The namespace left by running the python blocks of the manifold-inference tutorial."""
    text = (DOCS / "tutorials" / "manifold_inference.md").read_text(encoding="utf-8")
    namespace: dict = {"__name__": "__docs__"}
    for i, block in enumerate(re.findall(r"^```python\n(.*?)^```", text, re.S | re.M)):
        with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
            warnings.simplefilter("ignore")
            exec(compile(block, f"manifold_inference.md[block {i}]", "exec"), namespace)
    return namespace


def direction() -> Path:
    from sbi_manifold.plots import sphere_scatter

    ns = tutorial()
    path = IMG / "direction_posterior.png"
    sphere_scatter(
        ns["sir_samples"],
        reference=ns["reference"],
        truth=ns["theta_true"],
        estimate=ns["theta_map"],
        path=path,
        title="direction on S^2: NRE posterior (SIR, blue) over the exact one (grey)",
    )
    return path


def rotation() -> Path:
    from sbi_manifold.plots import rotation_scatter

    ns = tutorial()
    path = IMG / "rotation_posterior.png"
    rotation_scatter(
        ns["q_samples"],
        truth=ns["q_true"],
        estimate=ns["q_map"],
        path=path,
        title="rotation: R e_x (red), R e_y (green), R e_z (blue); star: truth, cross: MAP",
    )
    return path


def coverage() -> Path:
    from sbi_manifold.diagnostics import expected_coverage
    from sbi_manifold.plots import coverage_plot

    ns = tutorial()
    levels = np.linspace(0.05, 0.95, 19)
    pairs = (ns["theta_test"], ns["x_test"])
    results = [
        expected_coverage(ns[name], pairs, levels=levels, num_samples=100)
        for name in ("posterior", "bnre_posterior")
    ]
    path = IMG / "coverage.png"
    coverage_plot(results, labels=["NRE", "BNRE"], path=path)
    return path


def modes() -> Path:
    from simulators.grasping.vis import plot_prior_modes

    return Path(plot_prior_modes(str(IMG / "prior_modes.png")))


@cache
def grasp_scene():
    """(simulator, scene, a successful prior grasp or None) for the tutorial's scene."""
    from simulators.grasping import GraspSimulator

    sim = GraspSimulator(object_set="train")
    scene = sim.sample_scene(seed=SCENE_SEED)
    with torch.random.fork_rng():
        torch.manual_seed(0)
        hs = sim.prior(scene).sample((300,))
    outcomes = sim.simulate_many(hs, scene)
    good = [h for h, o in zip(hs, outcomes, strict=True) if o.success]
    return sim, scene, (good[0] if good else hs[0])


def grasp() -> Path:
    from simulators.grasping.vis import render_grasp

    sim, scene, h = grasp_scene()
    path = IMG / "grasp_scene.png"
    render_grasp(sim, scene, h, path)
    return path


def outcomes() -> Path:
    """One picture per outcome kind: prior draws of training scenes, simulated until each kind
    has been seen (collisions come from the paper's untruncated prior)."""
    from sbi_manifold.rotations import quaternion_to_matrix
    from simulators.grasping import GraspSimulator
    from simulators.grasping.vis import render_grasp

    wanted = {"success", "slipped", "no_contact", "collision"}
    path = IMG / "outcome_success.png"
    with GraspSimulator(object_set="train") as sim:
        for seed in range(SCENE_SEED, SCENE_SEED + 20):
            scene = sim.sample_scene(seed)
            with torch.random.fork_rng():
                torch.manual_seed(seed)
                prior = sim.prior(scene)
                hs = torch.cat([prior.sample((40,)), prior.base.sample((10,))]).double()
            for h, outcome in zip(hs, sim.simulate_many(hs, scene), strict=True):
                from_above = quaternion_to_matrix(h[3:].numpy())[2, 2] < -0.5  # the hand in view
                if outcome.reason in wanted and (outcome.reason != "collision" or from_above):
                    wanted.discard(outcome.reason)
                    render_grasp(sim, scene, h, IMG / f"outcome_{outcome.reason}.png")
            if not wanted:
                break
    return path


def depth() -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    _, scene, _ = grasp_scene()
    views = scene.depths[:3]
    fig, axes = plt.subplots(1, len(views), figsize=(4 * len(views), 3.3), layout="constrained")
    for k, (ax, d) in enumerate(zip(axes, views, strict=True)):
        image = ax.imshow(np.where(d > 0, d, np.nan), cmap="viridis")
        ax.set_title(f"camera {k}: noisy depth [m]", fontsize=9)
        ax.set_axis_off()
    fig.colorbar(image, ax=axes.tolist(), shrink=0.8)
    path = IMG / "depth_views.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def tsdf() -> Path:
    from simulators.grasping.vis import plot_tsdf_slices

    _, scene, _ = grasp_scene()
    return Path(
        plot_tsdf_slices(
            scene.volume,
            IMG / "tsdf_slices.png",
            title=f"TSDF V of scene {SCENE_SEED} ({scene.latent.object_name}), N = 40",
        )
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("figures", nargs="*", help=f"some of {', '.join(FIGURES)} (default: all)")
    names = parser.parse_args(argv).figures or list(FIGURES)
    unknown = sorted(set(names) - set(FIGURES))
    if unknown:
        parser.error(f"unknown figures {unknown}; choose from {list(FIGURES)}")
    torch.set_num_threads(1)
    IMG.mkdir(parents=True, exist_ok=True)
    for name in names:
        path = globals()[name]()
        print(f"{name}: {Path(path).relative_to(DOCS.parent)}")


if __name__ == "__main__":
    sys.path.insert(0, str(DOCS.parent))
    main()
