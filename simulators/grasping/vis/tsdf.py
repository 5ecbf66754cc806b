"""Pictures of a TSDF volume: horizontal and vertical slices, and the object's points.

``plot_tsdf_slices`` writes one PNG (matplotlib, Agg backend, no display needed) with

- top row: horizontal slices grid[:, :, k] at several heights above the table;
- bottom row: the vertical slices through the object's centroid along x and along y, and the
  object's surface points seen from above with their bounding box and principal axis.

Colours: the TSDF value in [-1, 1] on a diverging map (red = behind a surface, blue = free or
unobserved, white = the zero crossing, i.e. the surface).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sbi_manifold.rotations import quaternion_to_matrix
from simulators.grasping.context import check_grasps
from simulators.grasping.perception.tsdf import TSDFVolume

__all__ = ["plot_tsdf_slices", "plot_grasp_on_tsdf"]


def plot_tsdf_slices(
    volume: TSDFVolume | np.ndarray,
    path: str | Path,
    heights: tuple[float, ...] | None = None,
    title: str | None = None,
    dpi: int = 110,
) -> Path:
    """Write a PNG of a TSDF's slices and return its path.

    Args:
        volume: a TSDFVolume, or an (N, N, N) grid over the default 0.30 m workspace.
        path: the PNG file to write (folders are created).
        heights: z values in metres of the horizontal slices (default: 4 heights from one
            voxel above the table to the top of the object, or to 0.12 m without object).
        title: figure title.
        dpi: resolution of the PNG.

    Returns:
        the path written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not isinstance(volume, TSDFVolume):
        volume = TSDFVolume.from_grid(np.asarray(volume))
    n, vox = volume.resolution, volume.voxel_size
    try:
        points = volume.object_points()
        low, high = volume.object_bbox()
        pose = volume.object_pose()
    except ValueError:
        points, low, high, pose = np.zeros((0, 3)), None, None, None
    top = high[2] if high is not None else 0.12
    if heights is None:
        heights = tuple(np.linspace(1.5 * vox, max(top - 0.5 * vox, 2.5 * vox), 4))
    extent_xy = [
        volume.origin[0],
        volume.origin[0] + volume.size,
        volume.origin[1],
        volume.origin[1] + volume.size,
    ]
    kw = dict(cmap="RdBu", vmin=-1.0, vmax=1.0, origin="lower")

    ncols = max(len(heights), 3)
    fig, axes = plt.subplots(
        2, ncols, figsize=(3.2 * ncols + 1.0, 6.6), squeeze=False, layout="constrained"
    )
    for ax in axes.ravel():
        ax.set_visible(False)
    image = None
    for c, z in enumerate(heights):
        k = int(np.clip(np.floor((z - volume.origin[2]) / vox), 0, n - 1))
        ax = axes[0, c]
        ax.set_visible(True)
        image = ax.imshow(volume.grid[:, :, k].T, extent=extent_xy, **kw)
        ax.set_title(f"z = {volume.origin[2] + (k + 0.5) * vox:.3f} m (k = {k})", fontsize=9)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")

    centre = pose[:3] if pose is not None else volume.origin + volume.size / 2.0
    i = int(np.clip((centre[0] - volume.origin[0]) / vox, 0, n - 1))
    j = int(np.clip((centre[1] - volume.origin[1]) / vox, 0, n - 1))
    z_range = [volume.origin[2], volume.origin[2] + volume.size]
    for c, (sl, label, lo) in enumerate(
        [
            (volume.grid[:, j, :], f"y = {centre[1]:.3f} m", 0),
            (volume.grid[i, :, :], f"x = {centre[0]:.3f} m", 1),
        ]
    ):
        ax = axes[1, c]
        ax.set_visible(True)
        ext = [volume.origin[lo], volume.origin[lo] + volume.size, *z_range]
        ax.imshow(sl.T, extent=ext, **kw)
        ax.set_title(f"vertical slice at {label}", fontsize=9)
        ax.set_xlabel("xy"[lo] + " [m]")
        ax.set_ylabel("z [m]")

    ax = axes[1, 2]
    ax.set_visible(True)
    ax.set_title(f"object points ({len(points)}) from above", fontsize=9)
    if len(points):
        ax.scatter(points[:, 0], points[:, 1], s=2, c=points[:, 2], cmap="viridis")
        ax.add_patch(plt.Rectangle(low[:2], *(high[:2] - low[:2]), fill=False, color="k"))
        d = 0.5 * float(np.max(high[:2] - low[:2]))
        ax.plot(
            pose[0] + d * np.array([-1, 1]) * np.cos(pose[3]),
            pose[1] + d * np.array([-1, 1]) * np.sin(pose[3]),
            "r-",
            lw=1.5,
        )
    ax.set_xlim(extent_xy[:2])
    ax.set_ylim(extent_xy[2:])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")

    if image is not None:
        fig.colorbar(image, ax=axes[0, :].tolist(), shrink=0.8, label="TSDF / truncation")
    fig.suptitle(title or f"TSDF, N = {n}, voxel {1000 * vox:.1f} mm")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def plot_grasp_on_tsdf(volume: TSDFVolume, h: np.ndarray, path, title: str = "") -> Path:
    """A PNG of the object's TSDF surface points from above and from the side, with the
    grasp's TCP, approach axis (arrow) and closing direction (bar); ``h`` (7,) is
    (x, y, z, qw, qx, qy, qz). A grasp planned on a real camera's TSDF has no simulator to
    render it in: this is its picture (``sbi-grasp grasp --depth``).

    Raises:
        ValueError: ``h`` is not one grasp of 7 finite numbers with a unit quaternion
            (:func:`~simulators.grasping.context.check_grasps`), or the TSDF shows no object.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grasps = check_grasps(h)
    if len(grasps) != 1:
        raise ValueError(f"plot_grasp_on_tsdf draws one grasp (7,), got {len(grasps)} grasps")
    h = grasps[0]
    points = volume.object_points()
    rot = quaternion_to_matrix(h[3:])
    approach, closing = rot[:, 2], rot[:, 0]
    fig, axes = plt.subplots(1, 2, figsize=(9, 4.5))
    for ax, (i, j), name in zip(axes, ((0, 1), (0, 2)), ("top view (x, y)", "side view (x, z)"),
                                strict=True):  # fmt: skip
        ax.scatter(points[:, i], points[:, j], s=2, color="grey")
        ax.scatter([h[i]], [h[j]], color="red", zorder=3, label="TCP")
        tail = (h[i] - 0.08 * approach[i], h[j] - 0.08 * approach[j])
        ax.annotate("", xy=(h[i], h[j]), xytext=tail, arrowprops={"arrowstyle": "->", "color": "r"})
        ax.plot([h[i] - 0.04 * closing[i], h[i] + 0.04 * closing[i]],
                [h[j] - 0.04 * closing[j], h[j] + 0.04 * closing[j]], color="blue",
                label="the hand closes along")  # fmt: skip
        ax.set_aspect("equal")
        ax.set_title(name, fontsize=9)
    axes[0].legend(fontsize=8)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
