r"""A :class:`~sbi_manifold.nn.RatioNetwork` evaluated at one fixed observation, with the
observation and the feature map folded into the head's first layer.

Inference (MAP, MCMC, sampling) evaluates :math:`\log r(\theta, x)` at many :math:`\theta` for
one embedding :math:`e = e_x(x)`. The head's first layer computes

.. math::

    h_0 = W_\phi \, \phi(\theta) + W_e \, e + b .

Every feature map of :class:`~sbi_manifold.nn.ParameterFeatures` is, factor by factor, affine in
a *lift* :math:`u_f(\theta_f)`: the coordinates themselves on :math:`\mathbb{R}^n` (z-scoring or
the box map) and on :math:`S^n` (the identity), and :math:`\operatorname{vec}(q q^\top)` (16
entries) on the unit quaternions, since both the entries of :math:`q q^\top` and those of
:math:`R(q)` are quadratic forms in :math:`q` plus constants. So
:math:`\phi(\theta) = k + \sum_f A_f^\top u_f(\theta_f)` and

.. math::

    h_0 = c + \sum_f u_f(\theta_f)\, B_f, \qquad B_f = A_f W_\phi^\top, \qquad
    c = k W_\phi^\top + e W_e^\top + b,

where :math:`c` is computed once per observation. The affine map :math:`(k, A_f)` is read off the
feature module itself: :math:`k = \phi(0)`, the linear coefficients from :math:`\phi(e_i) - k`,
and a quadratic form's from polarisation (``rotations.quadratic_form``), :math:`S_{ii} =
\phi(e_i) - k` and :math:`2 S_{ij} = \phi(e_i + e_j) - \phi(e_i) - \phi(e_j) + k`. It is then
checked on random points against the module; a feature map that is not of this form is not folded.

Per gradient step this replaces the feature map's dozen small tensor operations, the
concatenation with the embedding and the first layer's full product by the lifts, concatenated,
and one product with the stacked :math:`B_f`: at the ten points of a MAP step, where the cost is
the operations' dispatch, the head's forward and backward pass is about a third faster (0.081 s
against 0.13 s over 300 steps, ``benchmarks/map_speed.py``). The folded function
is for inference: it is differentiable in :math:`\theta` and detached from the weights (train
with ``log_ratio_from_embedding``).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from sbi_manifold.rotations import quadratic_form
from sbi_manifold.utils.shapes import broadcast_shapes

__all__ = ["FoldedRatio", "fold_features"]


def _lift(kind: str, piece: Tensor) -> Tensor:
    """u_f of one factor's coordinates (*, d): the coordinates, or vec(q q^T) (*, 16)."""
    if kind == "quaternion":
        return (piece[..., :, None] * piece[..., None, :]).flatten(-2)
    return piece


def fold_features(features: nn.Module) -> tuple[Tensor, list[Tensor]] | None:
    r"""The affine map of a feature module in the lifts: ``(k (F,), [A_f (U_f, F)])`` with
    :math:`\phi(\theta) = k + \sum_f u_f(\theta_f) A_f`, in float64, or None when the module is
    not of that form (checked on random points).

    Args:
        features: a :class:`~sbi_manifold.nn.ParameterFeatures` (``kinds``, ``dims`` and
            ``forward``).
    """
    kinds = [kind for kind, _ in features.kinds]
    dims = list(features.dims)
    total = sum(dims)

    def phi(points: Tensor) -> Tensor:
        with torch.no_grad():
            return features(points.to(_dtype_of(features))).double()

    k = phi(torch.zeros(1, total))[0]
    blocks, start = [], 0
    for kind, d in zip(kinds, dims, strict=True):
        if kind == "quaternion":
            # phi - k is a quadratic form in this factor, sum_ij q_i q_j S_ij = vec(q q^T) S
            form = quadratic_form(lambda q, at=start: phi(_place(q, at, total)) - k, d)
            blocks.append(form.reshape(d * d, -1))
        else:
            eye = torch.eye(total, dtype=torch.float64)[start : start + d]
            blocks.append(phi(eye) - k)  # (d, F): phi(e_i) - k, linear
        start += d
    # The check: the folded map must reproduce the module (else it is not of this form).
    gen = torch.Generator().manual_seed(0)
    points = torch.randn(8, total, generator=gen, dtype=torch.float64)
    folded = k + sum(
        _lift(kind, piece) @ block
        for kind, piece, block in zip(kinds, points.split(dims, -1), blocks, strict=True)
    )
    reference = phi(points)
    if not torch.allclose(folded, reference, rtol=1e-4, atol=1e-4 * (1 + reference.abs().max())):
        return None
    return k, blocks


def _place(points: Tensor, start: int, total: int) -> Tensor:
    """Points ``(P, d)`` of one factor as points ``(P, total)`` of the product (zeros
    elsewhere)."""
    out = torch.zeros(len(points), total, dtype=points.dtype)
    out[:, start : start + points.shape[1]] = points
    return out


def _dtype_of(module: nn.Module) -> torch.dtype:
    for tensor in module.buffers():
        if tensor.is_floating_point():
            return tensor.dtype
    return torch.float32


class FoldedRatio:
    r"""``theta (*S, D) -> log r (*broadcast(S, S'))`` of a network at a fixed embedding
    ``(*S', E)``, with its first layer folded (module docstring).

    Args:
        features: the network's :class:`~sbi_manifold.nn.ParameterFeatures`.
        fold: ``fold_features(features)``.
        head: the network's :class:`~sbi_manifold.nn.ResidualMLP` on ``[phi, e]``.
        embedding: the observation's embedding ``(*S', E)``.
    """

    def __init__(
        self,
        features: nn.Module,
        fold: tuple[Tensor, list[Tensor]],
        head: nn.Module,
        embedding: Tensor,
    ) -> None:
        k, blocks = fold
        weight, bias = head.inp.weight, head.inp.bias
        num_features = k.shape[0]
        with torch.no_grad():
            w_phi = weight[:, :num_features].double()  # (H, F)
            w_e = weight[:, num_features:]  # (H, E)
            c = k @ w_phi.T  # (H,)
            self.offset = (embedding.to(weight.dtype) @ w_e.T + bias + c.to(weight.dtype)).detach()
            # (sum_f U_f, H): the lifts are concatenated and multiplied at once.
            self.weight = torch.cat([b @ w_phi.T for b in blocks], 0).to(weight.dtype)
        self.kinds = [kind for kind, _ in features.kinds]
        self.dims = list(features.dims)
        self.theta_dim = sum(self.dims)
        self.head = head

    def __call__(self, theta: Tensor) -> Tensor:
        if theta.dim() < 1 or theta.shape[-1] != self.theta_dim:
            raise ValueError(
                f"theta must have shape (*batch, {self.theta_dim}) but has shape "
                f"{tuple(theta.shape)}."
            )
        try:
            broadcast_shapes(theta.shape[:-1], self.offset.shape[:-1])
        except RuntimeError:
            raise ValueError(
                f"theta of batch shape {tuple(theta.shape[:-1])} and the embedding of batch "
                f"shape {tuple(self.offset.shape[:-1])} do not broadcast."
            ) from None
        pieces = theta.split(self.dims, -1) if len(self.dims) > 1 else (theta,)
        lifts = [_lift(kind, piece) for kind, piece in zip(self.kinds, pieces, strict=True)]
        u = lifts[0] if len(lifts) == 1 else torch.cat(lifts, -1)
        if u.dim() == 2 and self.offset.dim() <= 2:
            h = torch.addmm(self.offset, u, self.weight)
        else:
            h = self.offset + u @ self.weight
        return self.head.from_first_layer(h).squeeze(-1)
