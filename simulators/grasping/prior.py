r"""The grasp prior p(h | V) = p(x | V) p(q) over hand configurations h = (x, q) in R^3 x S^3.

Position (paper, "Priors"): u ~ U([-1, 1]^3) mapped by the bijection
B(u; V) = low + (u + 1) (high - low) / 2 onto the axis-aligned bounding box [low, high] of the
object's voxels in the TSDF V (``UniformBox.to_unit`` / ``from_unit`` are B^-1 and B).

Orientation: a mixture of 20 antipodal power-spherical components (De Cao & Aziz, 2020),

    p(q) = (1/20) sum_i [ PS(q; nu_i, kappa) / 2 + PS(q; -nu_i, kappa) / 2 ],   kappa = 8,

so p(q) = p(-q) (q and -q are the same rotation). The modes nu_i are TCP orientations in S.
Hand frame (``simulators.grasping.hand``): the TCP's +z (``APPROACH_AXIS``) points from the palm
into the object, and the fingers close along the TCP's x axis. The five main modes are one
top-down approach (approach along -z of S, ``top_down_quaternion()``) and four side approaches
(approach horizontal, along +x, +y, -x, -y of S: the top-down mode tilted by R_z(phi) R_y(-pi/2),
phi = k pi/2); each is taken at four rotations by j pi/2 about its own approach axis,
nu = nu_main (x) (cos(j pi/4), sin(j pi/4) a), a = APPROACH_AXIS: 5 x 4 = 20 modes.

Quaternions are (w, x, y, z); h is the flat tensor (x, y, z, qw, qx, qy, qz), event_shape (7,).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation
from torch import Tensor

from sbi_manifold.distributions import PowerSphericalMixture, ProductDistribution, UniformBox
from simulators.grasping.hand import APPROACH_AXIS, top_down_quaternion

__all__ = [
    "PriorConfig",
    "prior_modes",
    "orientation_prior",
    "grasp_prior",
    "GraspPrior",
    "GraspPriorFromTSDF",
    "plot_prior_modes",
]


def _to_scipy(q: np.ndarray) -> Rotation:
    return Rotation.from_quat(np.asarray(q)[..., [1, 2, 3, 0]])


def _from_scipy(rot: Rotation) -> np.ndarray:
    return rot.as_quat()[..., [3, 0, 1, 2]]


def prior_modes() -> np.ndarray:
    """The 20 modes nu_i as unit quaternions (w, x, y, z), shape (20, 4), float64.

    Rows 0-3: top-down (approach along -z of S); rows 4 + 4 k + j: side approach along
    (cos k pi/2, sin k pi/2, 0); j counts the rotations by j pi/2 about the approach axis.
    Signs are fixed so that w >= 0 (the prior is antipodal anyway).
    """
    top = _to_scipy(top_down_quaternion())
    mains = [top] + [
        Rotation.from_euler("z", k * math.pi / 2) * Rotation.from_euler("y", -math.pi / 2) * top
        for k in range(4)
    ]
    spins = [Rotation.from_rotvec(APPROACH_AXIS * j * math.pi / 2) for j in range(4)]
    modes = np.stack([_from_scipy(main * spin) for main in mains for spin in spins])
    modes[modes[:, 0] < 0] *= -1.0
    return modes


@dataclass(frozen=True)
class PriorConfig:
    """Parameters of p(h | V).

    Args:
        concentration: kappa of every power-spherical component (8 in the paper).
        padding: metres added on every side of the object's bounding box (0 in the paper).
        min_extent: smallest side of the position box (m); thinner boxes are widened about
            their centre, so that a flat object still gives a proper uniform law.
    """

    concentration: float = 8.0
    padding: float = 0.0
    min_extent: float = 0.0075


def orientation_prior(
    concentration: float = 8.0, validate_args: bool | None = None
) -> PowerSphericalMixture:
    """p(q): the antipodal 20-mode power-spherical mixture on S^3 (event_shape (4,))."""
    locs = torch.as_tensor(prior_modes(), dtype=torch.get_default_dtype())
    return PowerSphericalMixture(locs, concentration, antipodal=True, validate_args=validate_args)


def _position_box(
    low: Tensor, high: Tensor, config: PriorConfig, validate_args: bool | None
) -> UniformBox:
    low, high = low - config.padding, high + config.padding
    centre, half = (low + high) / 2, torch.clamp((high - low) / 2, min=config.min_extent / 2)
    return UniformBox(centre - half, centre + half, validate_args=validate_args)


def grasp_prior(
    bbox_low: Sequence[float] | np.ndarray | Tensor,
    bbox_high: Sequence[float] | np.ndarray | Tensor,
    config: PriorConfig | None = None,
    validate_args: bool | None = None,
) -> ProductDistribution:
    """p(h | V) for an object's bounding box.

    Args:
        bbox_low, bbox_high: box corners, shape (3,) or batched (B, 3), world frame, metres.
        config: kappa, padding and minimum box side.
        validate_args: torch's argument checks (its default when None); with checks,
            ``log_prob`` of a point outside the support raises, without it returns -inf.

    Returns:
        ProductDistribution [UniformBox, PowerSphericalMixture], event_shape (7,), batch_shape
        () or (B,). Its ``distributions[0]`` has ``to_unit`` / ``from_unit``.
    """
    config = config or PriorConfig()
    dtype = torch.get_default_dtype()
    low = torch.as_tensor(np.asarray(bbox_low, dtype=np.float64), dtype=dtype)
    high = torch.as_tensor(np.asarray(bbox_high, dtype=np.float64), dtype=dtype)
    if low.shape != high.shape or low.shape[-1:] != (3,) or low.dim() > 2:
        raise ValueError(f"bbox_low and bbox_high must both have shape (3,) or (B, 3), got "
                         f"{tuple(low.shape)} and {tuple(high.shape)}")
    if not (torch.isfinite(low).all() and torch.isfinite(high).all()):
        raise ValueError("bbox_low and bbox_high must be finite")
    if (high < low).any():
        raise ValueError(f"bbox_high must be >= bbox_low, got low {low.tolist()} high "
                         f"{high.tolist()}")
    box = _position_box(low, high, config, validate_args)
    orientation = orientation_prior(config.concentration, validate_args)
    if box.batch_shape:
        orientation = orientation.expand(box.batch_shape)
    return ProductDistribution([box, orientation], validate_args=validate_args)


class GraspPrior:
    """Callable ``(bbox_low, bbox_high) -> p(h | V)``; see :func:`grasp_prior`."""

    def __init__(self, config: PriorConfig | None = None) -> None:
        self.config = config or PriorConfig()

    def __call__(self, bbox_low, bbox_high) -> ProductDistribution:
        return grasp_prior(bbox_low, bbox_high, self.config)

    @property
    def modes(self) -> np.ndarray:
        """(20, 4) mode quaternions (w, x, y, z)."""
        return prior_modes()


class GraspPriorFromTSDF:
    """Conditional prior p(h | V): a batch of TSDF grids or boxes -> a batched distribution.

    Args:
        config: the prior's parameters.
        size, origin: the TSDF cube (side l and lower corner), as in ``tsdf.TSDFVolume``.

    ``__call__(context)`` takes grids (B, N, N, N) or (B, 1, N, N, N), or boxes (B, 2, 3) / (B, 6)
    (low then high), and returns a distribution with batch_shape (B,) and event_shape (7,)
    (the ``ConditionalPrior`` protocol of ``sbi_manifold.distributions``). A grid in which no
    object is found gives the whole workspace as the position box.
    """

    def __init__(
        self,
        config: PriorConfig | None = None,
        size: float = 0.30,
        origin: Sequence[float] = (-0.15, -0.15, 0.0),
    ) -> None:
        self.config = config or PriorConfig()
        self.size = float(size)
        self.origin = np.asarray(origin, dtype=np.float64)

    def bboxes(self, context: Tensor | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Box corners low (B, 3) and high (B, 3) of each context item."""
        ctx = context.detach().cpu().numpy() if isinstance(context, Tensor) else np.asarray(context)
        if ctx.ndim == 3 and ctx.shape[1:] == (2, 3):
            return ctx[:, 0].astype(np.float64), ctx[:, 1].astype(np.float64)
        if ctx.ndim == 2 and ctx.shape[1] == 6:
            return ctx[:, :3].astype(np.float64), ctx[:, 3:].astype(np.float64)
        if ctx.ndim == 5 and ctx.shape[1] == 1:
            ctx = ctx[:, 0]
        if ctx.ndim != 4 or len(set(ctx.shape[1:])) != 1:
            raise ValueError(f"context must be grids (B, N, N, N) or (B, 1, N, N, N), or boxes "
                             f"(B, 2, 3) or (B, 6); got shape {ctx.shape}")
        from simulators.grasping.tsdf import TSDFVolume

        lows, highs = [], []
        for grid in ctx:
            try:
                low, high = TSDFVolume(grid, self.size, self.origin).object_bbox()
            except ValueError:  # no object voxels: fall back on the whole workspace
                low, high = self.origin, self.origin + self.size
            lows.append(low)
            highs.append(high)
        return np.stack(lows), np.stack(highs)

    def __call__(self, context: Tensor | np.ndarray) -> ProductDistribution:
        low, high = self.bboxes(context)
        return grasp_prior(low, high, self.config)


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
            rot = _to_scipy(modes[4 * panel + j]).as_matrix()
            approach, closing = rot @ APPROACH_AXIS, rot[:, 0]
            palm = -(length + 0.012 * j) * approach  # staggered so that the four bars show
            ax.quiver(*palm, *(0.8 * length * approach), color="k", arrow_length_ratio=0.15)
            bar = np.stack([palm - 0.05 * closing, palm + 0.05 * closing])
            ax.plot(*bar.T, color=colours[j], lw=3, label=f"{j} x pi/2")
            ax.scatter(*(palm + 0.05 * closing), color=colours[j], s=25)
        ax.set_title(titles[panel])
        ax.set_xlim(-0.15, 0.15)
        ax.set_ylim(-0.15, 0.15)
        ax.set_zlim(-0.15, 0.15)
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        ax.set_zlabel("z")
        ax.set_box_aspect((1, 1, 1))
    fig.axes[0].legend(loc="upper left", fontsize=7, title="rotation about approach",
                       title_fontsize=7)
    fig.suptitle("Grasp prior: 20 orientation modes (black: approach axis, TCP +z; bar: closing "
                 "direction, TCP x; dot marks its + end)")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)
