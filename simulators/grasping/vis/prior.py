"""Pictures of the grasp prior's orientation modes."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sbi_manifold.rotations import quaternion_to_matrix
from simulators.grasping.hand.frames import APPROACH_AXIS
from simulators.grasping.prior.paper import prior_modes

__all__ = ["plot_prior_modes"]


def plot_prior_modes(path: str = "docs/img/prior_modes.png", length: float = 0.12) -> str:
    """Draw the 20 orientation modes and save a PNG; returns the path.

    One panel per main mode (top-down, then the four side approaches). In each, a grey cube
    stands for the object at the origin; every mode is a small hand frame placed ``length``
    back along its approach axis (staggered by 12 mm per rotation): the approach axis (+z of
    the TCP) as a black arrow into the object and the closing direction (TCP x axis) as a
    coloured bar, one colour per rotation j pi/2 about the approach axis.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    modes = prior_modes()
    titles = ["top-down", "side, along +x", "side, along +y", "side, along -x", "side, along -y"]
    colours = ["tab:red", "tab:green", "tab:blue", "tab:orange"]
    fig = plt.figure(figsize=(17, 4))
    cube = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * 0.03
    for panel in range(5):
        ax = fig.add_subplot(1, 5, panel + 1, projection="3d")
        for a in range(8):
            for b in range(a + 1, 8):
                if np.sum(cube[a] != cube[b]) == 1:
                    ax.plot(*zip(cube[a], cube[b], strict=False), color="0.6", lw=1)
        for j in range(4):
            rot = quaternion_to_matrix(modes[4 * panel + j])
            approach, closing = rot @ APPROACH_AXIS, rot[:, 0]
            back = -(length + 0.012 * j) * approach  # staggered so that the four bars show
            ax.quiver(*back, *(0.8 * length * approach), color="k", arrow_length_ratio=0.15)
            bar = np.stack([back - 0.05 * closing, back + 0.05 * closing])
            ax.plot(*bar.T, color=colours[j], lw=3, label=f"{j} x pi/2")
            ax.scatter(*(back + 0.05 * closing), color=colours[j], s=25)
        ax.set_title(titles[panel])
        ax.set_xlim(-0.15, 0.15)
        ax.set_ylim(-0.15, 0.15)
        ax.set_zlim(-0.15, 0.15)
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        ax.set_zlabel("z")
        ax.set_box_aspect((1, 1, 1))
    fig.axes[0].legend(
        loc="upper left", fontsize=7, title="rotation about approach", title_fontsize=7
    )
    fig.suptitle(
        "Grasp prior: 20 orientation modes (black: approach axis, TCP +z; bar: closing "
        "direction, TCP x; dot marks its + end)"
    )
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)
