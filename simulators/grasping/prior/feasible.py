r"""The paper's grasp prior truncated to the hand configurations that V does not rule out.

.. math::

    p(h \mid V) = \frac{p_\text{paper}(h \mid V)\, 1[h \in F(V)]}{Z(V)},
    \qquad Z(V) = \int_{F(V)} p_\text{paper}(h \mid V)\, dh,

where :math:`F(V)` holds the grasps whose open hand, at the pre-grasp pose, along the straight
approach and at h, clears the table plane and the object surface that the TSDF shows
(:mod:`simulators.grasping.hand.clearance`; V only, never the true scene).

- ``sample``: batched rejection from :math:`p_\text{paper}`: candidates are drawn in chunks for
  every V of the batch at once and kept where feasible, until each V has its draws. Exact.
- ``log_prob``: :math:`\log p_\text{paper}(h \mid V) - \log Z(V)` on :math:`F(V)`, and
  :math:`-\infty` outside. :math:`Z(V)` is the acceptance rate of the rejection sampler,
  estimated once per V from ``normalizer_draws`` seeded draws (a Monte Carlo estimate; its
  relative error is about :math:`\sqrt{(1 - Z) / (Z n)}`). It is a constant per V: the MAP
  :math:`\arg\max_h \log r(h) + \log p(h \mid V)` and its gradient do not depend on it, and
  inside :math:`F(V)` the gradient of the log density is that of the paper's prior.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import torch
from torch import Tensor
from torch.distributions import Distribution

from simulators.grasping.hand.base import Hand
from simulators.grasping.hand.clearance import HandBoxes, is_clear, open_hand_boxes
from simulators.grasping.hand.hands import as_hand

__all__ = ["ClearanceConfig", "FeasibleGraspPrior", "NoFeasibleGraspError"]


class NoFeasibleGraspError(ValueError):
    """No draw of the paper's prior clears what V shows, within the draw budget."""


@dataclass(frozen=True)
class ClearanceConfig:
    """What "V does not rule out h" means.

    Args:
        pregrasp_distance: d, the open hand's travel from the pre-grasp pose to h (m); the
            trial's own (``TrialConfig.pregrasp_distance``).
        margin: the hand's boxes are inflated by this much (m): half a 40^3 voxel, so that the
            test is conservative between the TSDF's surface points.
        table_top: height of the table plane (m), the workspace's lower face.
        chunk: candidates drawn per V in the first round of the rejection sampler; later
            rounds draw what the acceptance seen so far says is missing (at most 16 chunks).
        max_draws: draws per V after which sampling gives up (``NoFeasibleGraspError``).
        normalizer_draws: seeded draws that estimate Z(V).
    """

    pregrasp_distance: float = 0.20
    margin: float = 0.004
    table_top: float = 0.0
    chunk: int = 4096
    max_draws: int = 262_144
    normalizer_draws: int = 8192


class FeasibleGraspPrior(Distribution):
    """p(h | V) restricted to feasible grasps, for a batch of B scenes (module docstring).

    Args:
        base: the paper's prior, batch_shape () or (B,), event_shape (7,).
        points: the object's surface points of each V: a (P, 3) tensor for batch_shape (), or
            a sequence of B such tensors (metres, workspace frame).
        config: clearance parameters.
        hand: the hand whose open shape is swept (default the Robotiq 3F).
    """

    arg_constraints: dict = {}
    has_rsample = False

    def __init__(
        self,
        base: Distribution,
        points: Tensor | Sequence[Tensor],
        config: ClearanceConfig | None = None,
        hand: Hand | str | None = None,
        validate_args: bool | None = None,
    ) -> None:
        if base.event_shape != torch.Size((7,)) or len(base.batch_shape) > 1:
            raise ValueError(
                f"base must have event_shape (7,) and batch_shape () or (B,), got "
                f"{tuple(base.event_shape)} and {tuple(base.batch_shape)}"
            )
        self.base = base
        self.config = config or ClearanceConfig()
        self.hand = as_hand(hand)
        self.boxes: HandBoxes = open_hand_boxes(self.hand)
        batched = len(base.batch_shape) == 1
        point_sets = list(points) if batched else [points]
        if len(point_sets) != (base.batch_shape[0] if batched else 1):
            raise ValueError(f"points: one (P, 3) set per V, {base.batch_shape} expected")
        self.points = []
        for i, p in enumerate(point_sets):
            p = torch.as_tensor(p, dtype=torch.float32)
            if p.dim() != 2 or p.shape[-1] != 3 or not torch.isfinite(p).all():
                raise ValueError(f"points[{i}] must be finite with shape (P, 3), got {p.shape}")
            self.points.append(p)
        self._log_z: Tensor | None = None
        super().__init__(base.batch_shape, base.event_shape, validate_args=validate_args)

    @property
    def support(self):
        return self.base.support

    def with_margin(self, margin: float) -> FeasibleGraspPrior:
        """The same prior with the hand's boxes inflated by ``margin`` (m) instead: a stricter
        (larger margin) or looser feasible set on the same base and object points."""
        config = replace(self.config, margin=float(margin))
        points = self.points if self.batch_shape else self.points[0]
        return FeasibleGraspPrior(self.base, points, config, self.hand, validate_args=False)

    def _clear(self, h: Tensor, i: int) -> Tensor:
        """Whether grasps h (N, 7) clear what V number i shows, (N,) bool."""
        cfg = self.config
        return is_clear(
            h, self.points[i], self.boxes, cfg.pregrasp_distance, cfg.table_top, cfg.margin
        )

    def feasible(self, value: Tensor) -> Tensor:
        """Whether each h clears what its V shows; ``value`` (*S, *B, 7) -> (*S, *B) bool."""
        value = torch.as_tensor(value)
        b = len(self.points)
        flat = value.detach().reshape(-1, b, 7) if self.batch_shape else value.reshape(-1, 1, 7)
        ok = torch.stack([self._clear(flat[:, i], i) for i in range(b)], dim=1)
        return ok.reshape(value.shape[:-1])

    @torch.no_grad()
    def sample(self, sample_shape: torch.Size | Sequence[int] = ()) -> Tensor:
        """Draws (*sample_shape, *batch_shape, 7) by batched rejection from the paper's prior.

        Raises:
            NoFeasibleGraspError: a V for which ``max_draws`` draws gave fewer than asked.
            ValueError: a negative size in ``sample_shape``.
        """
        shape = torch.Size(sample_shape)
        if any(d < 0 for d in shape):
            raise ValueError(f"sample_shape must hold sizes >= 0, got {tuple(shape)}")
        n = math.prod(shape)
        if n == 0:  # no draw: nothing to reject
            return torch.empty(*shape, *self.batch_shape, 7)
        b = len(self.points)
        kept: list[list[Tensor]] = [[] for _ in range(b)]
        have = [0] * b
        drawn = 0
        cfg = self.config
        while min(have) < n:
            if drawn >= cfg.max_draws:
                worst = min(range(b), key=lambda i: have[i])
                raise NoFeasibleGraspError(
                    f"only {have[worst]} of {n} draws of the paper's prior clear what V shows "
                    f"(V number {worst} of the batch) after {drawn} draws; the TSDF leaves no "
                    "room for the open hand"
                )
            # After the first round, draw about what the observed acceptance says is missing.
            rate = max(min(have) / drawn, 1e-3) if drawn else 1.0
            size = int(min(max(cfg.chunk, 1.2 * (n - min(have)) / rate), 16 * cfg.chunk))
            chunk = self.base.sample((size,)).reshape(size, b, 7)
            drawn += size
            for i in range(b):
                if have[i] >= n:
                    continue
                h = chunk[:, i]
                ok = self._clear(h, i)
                kept[i].append(h[ok])
                have[i] += int(ok.sum())
        out = torch.stack([torch.cat(k)[:n] for k in kept], dim=1)  # (n, b, 7)
        return out.reshape(*shape, *self.batch_shape, 7)

    @property
    def log_normalizer(self) -> Tensor:
        """log Z(V), shape batch_shape: the log acceptance rate, estimated from
        ``normalizer_draws`` draws under a fixed seed (module docstring)."""
        if self._log_z is None:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(0)
                draws = self.base.sample((self.config.normalizer_draws,))
            rate = (
                self.feasible(draws)
                .double()
                .mean(dim=0)
                .clamp(min=1.0 / self.config.normalizer_draws)
            )
            self._log_z = rate.log().to(torch.get_default_dtype())
        return self._log_z

    def log_prob(self, value: Tensor) -> Tensor:
        """log p_paper(h | V) - log Z(V) where h is feasible, -inf elsewhere; differentiable
        in h inside the feasible set. ``value`` (*S, *B, 7) -> (*S, *B)."""
        value = torch.as_tensor(value)
        norm = value[..., 3:].norm(dim=-1)
        if not torch.isfinite(value).all() or ((norm - 1).abs() > 1e-4).any():
            raise ValueError(
                "log_prob: h must be finite with a unit quaternion h[..., 3:7] (largest "
                f"| |q| - 1 | = {float((norm - 1).abs().max()):.2e})"
            )
        inside = self.base.support.check(value)
        if not torch.is_tensor(inside):
            inside = torch.as_tensor(inside)
        # Out of the box the density is 0 (log -inf); the paper's prior is evaluated only inside.
        anchor = self._anchor().to(value.dtype).expand_as(value)
        base = self.base.log_prob(torch.where(inside[..., None], value, anchor))
        base = torch.where(inside, base, torch.full_like(base, -math.inf))
        ok = self.feasible(value) & inside
        inside = base - self.log_normalizer.to(base.dtype)
        return torch.where(ok, inside, torch.full_like(base, -math.inf))

    def _anchor(self) -> Tensor:
        """A point of the paper prior's support per V, (*B, 7): the box centre and a mode."""
        box, orientation = self.base.distributions
        centre = (box.low + box.high) / 2
        mode = orientation.locs[..., 0, :]
        return torch.cat([centre, mode.expand(*centre.shape[:-1], 4)], dim=-1)

    def __repr__(self) -> str:
        return f"FeasibleGraspPrior(batch_shape={tuple(self.batch_shape)}, {self.config})"
