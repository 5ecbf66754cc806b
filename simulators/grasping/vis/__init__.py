"""Pictures: a grasp in its scene (before and after the lift), TSDF slices, the prior's modes."""

from simulators.grasping.vis.grasp import render_grasp
from simulators.grasping.vis.prior import plot_prior_modes
from simulators.grasping.vis.render import render_rgb
from simulators.grasping.vis.tsdf import plot_grasp_on_tsdf, plot_tsdf_slices

__all__ = [
    "render_grasp",
    "render_rgb",
    "plot_tsdf_slices",
    "plot_grasp_on_tsdf",
    "plot_prior_modes",
]
