r"""The grasp prior p(h | V) = p(x | V) p(q) over hand configurations h = (x, q) in R^3 x S^3.

Position (paper, "Priors"): u ~ U([-1, 1]^3) mapped by the bijection
B(u; V) = low + (u + 1) (high - low) / 2 onto the axis-aligned bounding box [low, high] of the
object's voxels in the TSDF V (``UniformBox.to_unit`` / ``from_unit`` are B^-1 and B).

Orientation: a mixture of 20 antipodal power-spherical components (De Cao & Aziz, 2020),

    p(q) = (1/20) sum_i [ PS(q; nu_i, kappa) / 2 + PS(q; -nu_i, kappa) / 2 ],   kappa = 8,

so p(q) = p(-q) (q and -q are the same rotation). The modes nu_i are TCP orientations in S.
Hand frame (``simulators.grasping.hand.model``): the TCP's +z (``APPROACH_AXIS``) points from
the palm into the object, and the fingers close along the TCP's x axis. The five main modes are one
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

import numpy as np
import torch
from scipy.spatial.transform import Rotation
from torch import Tensor

from sbi_manifold.distributions import PowerSphericalMixture, ProductDistribution, UniformBox
from simulators.grasping.context import unpack_context
from simulators.grasping.hand.model import APPROACH_AXIS, top_down_quaternion
from simulators.grasping.perception.tsdf import TSDFVolume

__all__ = [
    "PriorConfig",
    "prior_modes",
    "position_box",
    "orientation_prior",
    "grasp_prior",
    "GraspPrior",
    "GraspPriorFromTSDF",
    "ContextGraspPrior",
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


def position_box(low: Tensor, high: Tensor, config: PriorConfig) -> tuple[Tensor, Tensor]:
    """Centre ``m`` and half-sides ``s`` of the position box of p(x | V): the object's box
    ``[low, high]`` padded by ``config.padding`` on every side, each side at least
    ``config.min_extent``. Shapes as ``low`` ((3,) or (B, 3))."""
    low, high = low - config.padding, high + config.padding
    centre = (low + high) / 2
    half = torch.clamp((high - low) / 2, min=config.min_extent / 2)
    return centre, half


def _position_prior(
    low: Tensor, high: Tensor, config: PriorConfig, validate_args: bool | None
) -> UniformBox:
    centre, half = position_box(low, high, config)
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
        raise ValueError(
            f"bbox_low and bbox_high must both have shape (3,) or (B, 3), got "
            f"{tuple(low.shape)} and {tuple(high.shape)}"
        )
    if not (torch.isfinite(low).all() and torch.isfinite(high).all()):
        raise ValueError("bbox_low and bbox_high must be finite")
    if (high < low).any():
        raise ValueError(
            f"bbox_high must be >= bbox_low, got low {low.tolist()} high {high.tolist()}"
        )
    box = _position_prior(low, high, config, validate_args)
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
            raise ValueError(
                f"context must be grids (B, N, N, N) or (B, 1, N, N, N), or boxes "
                f"(B, 2, 3) or (B, 6); got shape {ctx.shape}"
            )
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


class ContextGraspPrior:
    """p(h | V) over packed contexts: ``(B, N^3 + 10) -> Distribution`` with batch_shape (B,)
    and event_shape (7,) (the ``ConditionalPrior`` protocol). It reads only the boxes, so it
    costs nothing next to the network.

    Args:
        config: the prior's parameters (kappa, padding, minimum box side).
        resolution: N of the packed TSDF.
    """

    def __init__(self, config: PriorConfig | None = None, resolution: int = 40) -> None:
        self.config = config or PriorConfig()
        self.resolution = int(resolution)

    def __call__(self, context: Tensor) -> torch.distributions.Distribution:
        context = torch.as_tensor(context)
        if context.dim() == 1:
            context = context[None]
        _, _, low, high = unpack_context(context, self.resolution)
        return grasp_prior(low.double().numpy(), high.double().numpy(), self.config)

    def __repr__(self) -> str:
        return f"ContextGraspPrior({self.config})"
