r"""The grasp prior p(h | V) = p(x | V) p(q) over hand configurations h = (x, q) in R^3 x S^3.

Position (paper, "Priors"): u ~ U([-1, 1]^3) mapped by the bijection
B(u; V) = low + (u + 1) (high - low) / 2 onto the axis-aligned bounding box [low, high] of the
object's voxels in the TSDF V (``UniformBox.to_unit`` / ``from_unit`` are B^-1 and B).

Orientation: a mixture of 20 antipodal power-spherical components (De Cao & Aziz, 2020),

    p(q) = (1/20) sum_i [ PS(q; nu_i, kappa) / 2 + PS(q; -nu_i, kappa) / 2 ],   kappa = 8,

so p(q) = p(-q) (q and -q are the same rotation). The modes nu_i are TCP orientations in S, and
the hand's (``Hand.prior_modes``): the TCP's +z (``hand.frames.APPROACH_AXIS``) points from the
hand into the object, and the hand closes along the TCP's x axis. The paper's 20 modes (the
Robotiq 3F's) are one top-down approach (approach along -z of S) and four side approaches
(approach horizontal, along +x, +y, -x, -y of S: the top-down mode tilted by R_z(phi) R_y(-pi/2),
phi = k pi/2); each is taken at four rotations by j pi/2 about its own approach axis,
nu = nu_main (x) (cos(j pi/4), sin(j pi/4) a), a = APPROACH_AXIS: 5 x 4 = 20 modes
(``hand.frames.approach_modes``); a hand with other approaches has other modes.

Quaternions are (w, x, y, z); h is the flat tensor (x, y, z, qw, qx, qy, qz), event_shape (7,).
"""

from __future__ import annotations

import collections
import hashlib
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor

from sbi_manifold.distributions import PowerSphericalMixture, ProductDistribution, UniformBox
from simulators.grasping.context import unpack_context
from simulators.grasping.hand.base import Hand
from simulators.grasping.hand.hands import as_hand
from simulators.grasping.perception.tsdf import TSDFVolume
from simulators.grasping.prior.feasible import ClearanceConfig, FeasibleGraspPrior

#: The priors by name: the default truncated to feasible grasps, and the paper's.
PRIOR_KINDS = ("feasible", "paper")

__all__ = [
    "PRIOR_KINDS",
    "PriorConfig",
    "scene_prior",
    "object_points_of",
    "prior_modes",
    "position_box",
    "orientation_prior",
    "grasp_prior",
    "ContextGraspPrior",
]


def prior_modes(hand: Hand | str | None = None) -> np.ndarray:
    """The hand's modes nu_i as unit quaternions (w, x, y, z), shape (M, 4), float64
    (``Hand.prior_modes``). The Robotiq 3F's 20: rows 0-3 top-down (approach along -z of S),
    rows 4 + 4 k + j the side approach along (cos k pi/2, sin k pi/2, 0); j counts the
    rotations by j pi/2 about the approach axis. Signs are fixed so that w >= 0."""
    return as_hand(hand).prior_modes()


@dataclass(frozen=True)
class PriorConfig:
    """Parameters of p(h | V).

    Args:
        kind: ``"feasible"`` (default): the paper's prior truncated to the grasps that V does
            not rule out (:mod:`simulators.grasping.prior.feasible`); ``"paper"``: the
            paper's prior.
        concentration: kappa of every power-spherical component (8 in the paper).
        padding: metres added on every side of the object's bounding box (0 in the paper).
        min_extent: smallest side of the position box (m); thinner boxes are widened about
            their centre, so that a flat object still gives a proper uniform law.
        clearance: what "V does not rule out h" means (``kind="feasible"``).
    """

    kind: str = "feasible"
    concentration: float = 8.0
    padding: float = 0.0
    min_extent: float = 0.0075
    clearance: ClearanceConfig = field(default_factory=ClearanceConfig)

    @classmethod
    def from_dict(cls, values: dict) -> PriorConfig:
        """Inverse of ``dataclasses.asdict`` (the nested clearance included)."""
        values = dict(values)
        if isinstance(values.get("clearance"), dict):
            values["clearance"] = ClearanceConfig(**values["clearance"])
        return cls(**values)

    def __post_init__(self) -> None:
        if self.kind not in PRIOR_KINDS:
            raise ValueError(f"PriorConfig.kind must be one of {PRIOR_KINDS}, got {self.kind!r}")
        for name, positive in (("concentration", False), ("padding", False), ("min_extent", True)):
            value = getattr(self, name)
            if not (math.isfinite(value) and (value > 0 if positive else value >= 0)):
                raise ValueError(
                    f"PriorConfig.{name} must be a finite number {'>' if positive else '>='} 0, "
                    f"got {value}"
                )


def scene_prior(
    bbox_low,
    bbox_high,
    points,
    config: PriorConfig | None = None,
    hand: Hand | str | None = None,
) -> torch.distributions.Distribution:
    """p(h | V) of one scene or a batch: the paper's prior on the object's box, truncated to
    feasible grasps unless ``config.kind == "paper"``.

    Args:
        bbox_low, bbox_high: the object's box, (3,) or (B, 3).
        points: the object's surface points in V, (P, 3), or a list of B of them.
        config: the prior's parameters.
        hand: the hand (its modes shape p(q), its open shape decides feasibility; default the
            Robotiq 3F).
    """
    config, hand = config or PriorConfig(), as_hand(hand)
    paper = grasp_prior(bbox_low, bbox_high, config, hand=hand)
    if config.kind == "paper":
        return paper
    return FeasibleGraspPrior(paper, points, config.clearance, hand)


_POINTS_CACHE: collections.OrderedDict[tuple[bytes, float], Tensor] = collections.OrderedDict()
_POINTS_CACHE_SIZE = 8192


def object_points_of(grid: Tensor | np.ndarray, size: float = 0.30) -> Tensor:
    """The object's surface points (P, 3) of a TSDF grid (N, N, N) over the workspace cube of
    side ``size`` (``TSDFVolume.object_points``), cached by a digest of the grid's contents."""
    arr = np.ascontiguousarray(np.asarray(grid, dtype=np.float32))
    key = (hashlib.sha1(arr.tobytes()).digest(), float(size))
    points = _POINTS_CACHE.get(key)
    if points is None:
        volume = TSDFVolume(arr, size, (-size / 2, -size / 2, 0.0))
        points = torch.as_tensor(volume.object_points(), dtype=torch.float32)
        _POINTS_CACHE[key] = points
        if len(_POINTS_CACHE) > _POINTS_CACHE_SIZE:
            _POINTS_CACHE.popitem(last=False)
    else:
        _POINTS_CACHE.move_to_end(key)
    return points


def orientation_prior(
    concentration: float = 8.0,
    validate_args: bool | None = None,
    hand: Hand | str | None = None,
) -> PowerSphericalMixture:
    """p(q): the antipodal power-spherical mixture on S^3 over the hand's modes (20 for the
    Robotiq 3F), event_shape (4,)."""
    locs = torch.as_tensor(prior_modes(hand), dtype=torch.get_default_dtype())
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
    hand: Hand | str | None = None,
) -> ProductDistribution:
    """p(h | V) for an object's bounding box.

    Args:
        bbox_low, bbox_high: box corners, shape (3,) or batched (B, 3), world frame, metres.
        config: kappa, padding and minimum box side.
        hand: the hand whose modes p(q) mixes (default the Robotiq 3F).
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
    orientation = orientation_prior(config.concentration, validate_args, hand)
    if box.batch_shape:
        orientation = orientation.expand(box.batch_shape)
    return ProductDistribution([box, orientation], validate_args=validate_args)


class ContextGraspPrior:
    """p(h | V) over packed contexts: ``(B, N^3 + 10) -> Distribution`` with batch_shape (B,)
    and event_shape (7,) (the ``ConditionalPrior`` protocol). The paper's prior reads only the
    boxes; the feasible one also the object's surface points of each packed TSDF (cached by
    the grid's contents, so a scene seen again costs a hash).

    Args:
        config: the prior's parameters.
        resolution: N of the packed TSDF.
        size: side of the workspace cube the TSDF covers (m).
        hand: the hand (default the Robotiq 3F).
    """

    def __init__(
        self,
        config: PriorConfig | None = None,
        resolution: int = 40,
        size: float = 0.30,
        hand: Hand | str | None = None,
    ) -> None:
        self.config = config or PriorConfig()
        self.resolution = int(resolution)
        self.size = float(size)
        self.hand = as_hand(hand)

    def __call__(self, context: Tensor) -> torch.distributions.Distribution:
        context = torch.as_tensor(context)
        if context.dim() == 1:
            context = context[None]
        grid, _, low, high = unpack_context(context, self.resolution)
        points = None
        if self.config.kind == "feasible":
            points = [object_points_of(g.detach().cpu().numpy(), self.size) for g in grid]
        return scene_prior(
            low.double().cpu().numpy(),
            high.double().cpu().numpy(),
            points,
            self.config,
            self.hand,
        )

    def __repr__(self) -> str:
        return f"ContextGraspPrior({self.config}, hand={self.hand.name!r})"
