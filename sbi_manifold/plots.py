r"""Plots for manifold posteriors: coverage curves, directions on S^2, rotations.

Figures are built with :class:`matplotlib.figure.Figure` directly (no pyplot state, any
backend). Directions :math:`u \in S^2` are drawn in the Mollweide (equal-area) projection of
longitude :math:`\operatorname{atan2}(u_y, u_x)` and latitude :math:`\arcsin u_z`; a rotation
:math:`R(q)` is drawn as the three directions :math:`R e_x, R e_y, R e_z`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import torch
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from torch import Tensor

from sbi_manifold.diagnostics import CoverageResult

__all__ = ["coverage_plot", "sphere_scatter", "rotation_scatter", "lon_lat"]


def lon_lat(points: Tensor) -> tuple[Tensor, Tensor]:
    """Longitude in [-pi, pi] and latitude in [-pi/2, pi/2] of unit vectors (N, 3)."""
    p = points / points.norm(dim=-1, keepdim=True)
    return torch.atan2(p[:, 1], p[:, 0]), torch.asin(p[:, 2].clamp(-1, 1))


def _save(fig: Figure, path: str | Path | None) -> None:
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=120, bbox_inches="tight")


def coverage_plot(
    results: CoverageResult | Sequence[CoverageResult],
    labels: Sequence[str] | None = None,
    ax: Axes | None = None,
    path: str | Path | None = None,
) -> Figure:
    """Empirical against nominal coverage, with the diagonal and +-2 standard errors.

    Args:
        results: one or several :class:`CoverageResult`.
        labels: one label per result.
        ax: axes to draw into (default: a new figure).
        path: where to save the figure (PNG, PDF, ...), or None.
    """
    results = [results] if isinstance(results, CoverageResult) else list(results)
    labels = list(labels) if labels is not None else [f"posterior {i}" for i in range(len(results))]
    if len(labels) != len(results):
        raise ValueError(f"labels must have {len(results)} entries, got {len(labels)}")
    if ax is None:
        fig = Figure(figsize=(4, 4))
        ax = fig.add_subplot()
    fig = ax.figure
    ax.plot([0, 1], [0, 1], color="0.5", linestyle="--", linewidth=1, label="nominal")
    for res, label in zip(results, labels, strict=True):
        lv, cov, se = res.levels.numpy(), res.coverage.numpy(), res.stderr.numpy()
        ax.fill_between(lv, lv - 2 * se, lv + 2 * se, color="0.85")
        ax.plot(lv, cov, marker="o", markersize=3, label=label)
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_xlabel("credibility level")
    ax.set_ylabel("empirical coverage")
    ax.legend(loc="upper left", fontsize=8)
    _save(fig, path)
    return fig


def sphere_scatter(
    points: Tensor,
    reference: Tensor | None = None,
    truth: Tensor | None = None,
    estimate: Tensor | None = None,
    ax: Axes | None = None,
    path: str | Path | None = None,
    title: str | None = None,
) -> Figure:
    """Directions on S^2 in the Mollweide projection.

    Args:
        points: samples (N, 3), e.g. from the posterior.
        reference: other samples (M, 3), e.g. the reference posterior, drawn underneath.
        truth: the true direction (3,), drawn as a star.
        estimate: a point estimate (3,) such as the MAP, drawn as a cross.
        ax: Mollweide axes to draw into (default: a new figure).
        path: where to save the figure, or None.
        title: axes title.
    """
    if points.dim() != 2 or points.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {tuple(points.shape)}")
    if ax is None:
        fig = Figure(figsize=(6, 3.4))
        ax = fig.add_subplot(projection="mollweide")
    fig = ax.figure
    if reference is not None:
        ax.scatter(*lon_lat(reference), s=2, alpha=0.3, color="0.5", label="reference")
    ax.scatter(*lon_lat(points), s=2, alpha=0.4, color="C0", label="samples")
    if truth is not None:
        ax.scatter(*lon_lat(truth.reshape(1, 3)), marker="*", s=120, color="C3", label="truth")
    if estimate is not None:
        ax.scatter(*lon_lat(estimate.reshape(1, 3)), marker="x", s=80, color="k", label="estimate")
    ax.grid(True, linewidth=0.3)
    ax.tick_params(labelsize=6)
    ax.legend(loc="lower right", fontsize=6, markerscale=1)
    if title:
        ax.set_title(title, fontsize=9)
    _save(fig, path)
    return fig


def rotation_scatter(
    quaternions: Tensor,
    truth: Tensor | None = None,
    estimate: Tensor | None = None,
    ax: Axes | None = None,
    path: str | Path | None = None,
    title: str | None = None,
) -> Figure:
    """Rotations as the images of the three axes, R e_x (red), R e_y (green), R e_z (blue).

    Args:
        quaternions: unit quaternions (N, 4), (w, x, y, z).
        truth, estimate: quaternions (4,) drawn as stars / crosses.
        ax, path, title: as in :func:`sphere_scatter`.
    """
    if quaternions.dim() != 2 or quaternions.shape[1] != 4:
        raise ValueError(f"quaternions must have shape (N, 4), got {tuple(quaternions.shape)}")
    if ax is None:
        fig = Figure(figsize=(6, 3.4))
        ax = fig.add_subplot(projection="mollweide")
    fig = ax.figure
    colors = ("C3", "C2", "C0")
    for axis, color in enumerate(colors):
        ax.scatter(*lon_lat(_rotate_axis(quaternions, axis)), s=2, alpha=0.3, color=color)
        for q, marker in ((truth, "*"), (estimate, "x")):
            if q is not None:
                d = _rotate_axis(q.reshape(1, 4), axis)
                ax.scatter(*lon_lat(d), marker=marker, s=100, color="k")
    ax.grid(True, linewidth=0.3)
    ax.tick_params(labelsize=6)
    if title:
        ax.set_title(title, fontsize=9)
    _save(fig, path)
    return fig


def _rotate_axis(q: Tensor, axis: int) -> Tensor:
    """Column ``axis`` of R(q): the image of the basis vector e_axis, shape (N, 3)."""
    q = q / q.norm(dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    cols = (
        (w * w + x * x - y * y - z * z, 2 * (x * y + w * z), 2 * (x * z - w * y)),
        (2 * (x * y - w * z), w * w - x * x + y * y - z * z, 2 * (y * z + w * x)),
        (2 * (x * z + w * y), 2 * (y * z - w * x), w * w - x * x - y * y + z * z),
    )
    return torch.stack(cols[axis], -1)
