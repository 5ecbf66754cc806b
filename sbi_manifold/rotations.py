r"""Unit quaternions and rotations, in one place: (w, x, y, z) order, Hamilton convention.

A unit quaternion :math:`q = (w, \mathbf{v})` rotates a vector :math:`p` as :math:`q p
q^{-1}`; :math:`q` and :math:`-q` are the same rotation. The rotation matrix, written as a
homogeneous quadratic form so that every entry is exact on the sphere and differentiable in the
ambient coordinates, is

.. math::

    R(q) = \begin{pmatrix}
    w^2+x^2-y^2-z^2 & 2(xy-wz) & 2(xz+wy) \\
    2(xy+wz) & w^2-x^2+y^2-z^2 & 2(yz-wx) \\
    2(xz-wy) & 2(yz+wx) & w^2-x^2-y^2+z^2
    \end{pmatrix}.

The Hamilton product :math:`p \otimes q` composes rotations: :math:`R(p \otimes q) = R(p) R(q)`.
The rotation angle between two unit quaternions is :math:`2 \arccos |\langle p, q\rangle|`,
computed here in the atan2 form of :meth:`~sbi_manifold.manifolds.Quaternion.dist`.

Every function takes torch tensors of shape ``(..., 4)`` (or ``(..., 3, 3)``, ``(..., 3)``) and
broadcasts over the leading dimensions; numpy arrays are accepted too and come back as float64
numpy arrays, so that simulators written in numpy use the same formulas.
"""

from __future__ import annotations

from typing import TypeVar

import numpy as np
import torch
from torch import Tensor

from sbi_manifold.utils.shapes import broadcast_shapes

__all__ = [
    "quaternion_to_matrix",
    "matrix_to_quaternion",
    "quaternion_multiply",
    "quaternion_conjugate",
    "quaternion_apply",
    "axis_angle_to_quaternion",
    "rotation_vector_to_quaternion",
    "quaternion_to_axis_angle",
    "rotation_angle",
    "canonical_quaternion",
    "random_quaternion",
    "quadratic_form",
]

ArrayT = TypeVar("ArrayT", Tensor, np.ndarray)


def _to_torch(*arrays: Tensor | np.ndarray) -> tuple[bool, list[Tensor]]:
    """(was_numpy, tensors): numpy inputs become float64 tensors."""
    was_numpy = any(not isinstance(a, Tensor) for a in arrays)
    out = [
        a if isinstance(a, Tensor) else torch.as_tensor(np.asarray(a, dtype=np.float64))
        for a in arrays
    ]
    if was_numpy:
        out = [a.double() for a in out]
    return was_numpy, out


def _back(was_numpy: bool, value: Tensor) -> Tensor | np.ndarray:
    return value.numpy() if was_numpy else value


def _check_last(value: Tensor, size: int, name: str) -> None:
    if value.dim() == 0 or value.shape[-1] != size:
        raise ValueError(f"{name} must have shape (..., {size}), got {tuple(value.shape)}")


def quaternion_to_matrix(q: ArrayT) -> ArrayT:
    """Rotation matrices ``(..., 3, 3)`` of unit quaternions ``q (..., 4)``, (w, x, y, z).

    The homogeneous form is used as is (no normalisation): exact on the sphere, differentiable,
    and for a quaternion of norm :math:`s` it returns :math:`s^2 R(q / s)`.
    """
    was_numpy, (q,) = _to_torch(q)
    _check_last(q, 4, "q")
    w, x, y, z = q.unbind(-1)
    rows = [
        w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z,
    ]  # fmt: skip
    return _back(was_numpy, torch.stack(rows, -1).reshape(*q.shape[:-1], 3, 3))


def matrix_to_quaternion(matrix: ArrayT) -> ArrayT:
    r"""Unit quaternions ``(..., 4)`` with ``w >= 0`` of rotation matrices ``(..., 3, 3)``.

    Shepperd's method: of the four candidates :math:`4 w^2 = 1 + \operatorname{tr} R`,
    :math:`4 x^2 = 1 + R_{00} - R_{11} - R_{22}`, ..., the largest is taken as the pivot and
    the other components follow from the off-diagonal sums and differences, which avoids
    dividing by a small number.
    """
    was_numpy, (m,) = _to_torch(matrix)
    if m.dim() < 2 or tuple(m.shape[-2:]) != (3, 3):
        raise ValueError(f"matrix must have shape (..., 3, 3), got {tuple(m.shape)}")
    r00, r01, r02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    r10, r11, r12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    r20, r21, r22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    candidates = torch.stack(
        [
            torch.stack([1 + r00 + r11 + r22, r21 - r12, r02 - r20, r10 - r01], -1),
            torch.stack([r21 - r12, 1 + r00 - r11 - r22, r01 + r10, r02 + r20], -1),
            torch.stack([r02 - r20, r01 + r10, 1 - r00 + r11 - r22, r12 + r21], -1),
            torch.stack([r10 - r01, r02 + r20, r12 + r21, 1 - r00 - r11 + r22], -1),
        ],
        -2,
    )  # row i is 4 q_i q (up to the pivot's sign)
    pivot = torch.diagonal(candidates, dim1=-2, dim2=-1).argmax(-1)
    row = candidates.gather(-2, pivot[..., None, None].expand(*pivot.shape, 1, 4)).squeeze(-2)
    q = row / torch.linalg.vector_norm(row, dim=-1, keepdim=True)
    return _back(was_numpy, canonical_quaternion(q))


def quaternion_multiply(p: ArrayT, q: ArrayT) -> ArrayT:
    r"""Hamilton product :math:`p \otimes q` of quaternions ``(..., 4)`` (broadcast).

    .. math:: p \otimes q = (p_w q_w - \mathbf{p} \cdot \mathbf{q},\;
              p_w \mathbf{q} + q_w \mathbf{p} + \mathbf{p} \times \mathbf{q}),

    so that :math:`R(p \otimes q) = R(p) R(q)`: ``q`` is applied first.
    """
    was_numpy, (p, q) = _to_torch(p, q)
    _check_last(p, 4, "p")
    _check_last(q, 4, "q")
    pw, px, py, pz = p.unbind(-1)
    qw, qx, qy, qz = q.unbind(-1)
    out = torch.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        -1,
    )
    return _back(was_numpy, out)


def quaternion_conjugate(q: ArrayT) -> ArrayT:
    """The conjugate (w, -x, -y, -z), the inverse rotation of a unit quaternion."""
    was_numpy, (q,) = _to_torch(q)
    _check_last(q, 4, "q")
    return _back(was_numpy, q * q.new_tensor([1.0, -1.0, -1.0, -1.0]))


def quaternion_apply(q: ArrayT, v: ArrayT) -> ArrayT:
    r"""Rotate vectors ``v (..., 3)`` by unit quaternions ``q (..., 4)``: :math:`R(q) v`.

    Computed as :math:`v + 2 w (\mathbf{u} \times v) + 2 \mathbf{u} \times (\mathbf{u} \times v)`
    with :math:`\mathbf{u} = (x, y, z)`, which needs no matrix.
    """
    was_numpy, (q, v) = _to_torch(q, v)
    _check_last(q, 4, "q")
    _check_last(v, 3, "v")
    w, u = q[..., :1], q[..., 1:]
    u, v = torch.broadcast_tensors(u, v)
    t = 2.0 * torch.linalg.cross(u, v, dim=-1)
    return _back(was_numpy, v + w * t + torch.linalg.cross(u, t, dim=-1))


def axis_angle_to_quaternion(axis: ArrayT, angle: ArrayT | float) -> ArrayT:
    r"""The rotation by ``angle`` (radians, ``(...)``) about ``axis (..., 3)``:
    :math:`(\cos(\phi/2), \sin(\phi/2)\, a / \|a\|)`."""
    was_numpy, (axis,) = _to_torch(axis)
    _check_last(axis, 3, "axis")
    norm = torch.linalg.vector_norm(axis, dim=-1, keepdim=True)
    if not bool((norm > 0).all()):
        raise ValueError("axis must be non-zero")
    half = 0.5 * torch.as_tensor(angle, dtype=axis.dtype, device=axis.device)
    lead = broadcast_shapes(half.shape, axis.shape[:-1])
    w = torch.cos(half)[..., None].expand(*lead, 1)
    v = (torch.sin(half)[..., None] * axis / norm).expand(*lead, 3)
    out = torch.cat([w, v], -1)
    return _back(was_numpy, out)


def rotation_vector_to_quaternion(omega: Tensor) -> Tensor:
    r"""The rotation by :math:`\|\omega\|` about :math:`\omega / \|\omega\|` for rotation vectors
    ``omega (..., 3)``: :math:`(\cos(\|\omega\|/2), \sin(\|\omega\|/2)\, \omega / \|\omega\|)`,
    the identity at :math:`\omega = 0` (where :func:`axis_angle_to_quaternion` has no axis)."""
    _check_last(omega, 3, "omega")
    angle = omega.norm(dim=-1, keepdim=True)
    axis = omega / angle.clamp_min(1e-12)
    return torch.cat([torch.cos(angle / 2), axis * torch.sin(angle / 2)], dim=-1)


def quaternion_to_axis_angle(q: ArrayT) -> tuple[ArrayT, ArrayT]:
    """(axis (..., 3), angle (...)) of unit quaternions, angle in [0, pi]; the axis is
    (1, 0, 0) for the identity."""
    was_numpy, (q,) = _to_torch(q)
    _check_last(q, 4, "q")
    q = canonical_quaternion(q)
    s = torch.linalg.vector_norm(q[..., 1:], dim=-1)
    angle = 2.0 * torch.atan2(s, q[..., 0])
    e0 = torch.zeros_like(q[..., 1:])
    e0[..., 0] = 1.0
    axis = torch.where(s[..., None] > 0, q[..., 1:] / s.clamp_min(1e-30)[..., None], e0)
    return _back(was_numpy, axis), _back(was_numpy, angle)


def rotation_angle(p: ArrayT, q: ArrayT) -> ArrayT:
    r"""The angle in :math:`[0, \pi]` of the rotation taking ``q`` to ``p`` (sign invariant),
    :math:`4 \operatorname{atan2}(\min(\|p - q\|, \|p + q\|), \max(\cdot))`."""
    was_numpy, (p, q) = _to_torch(p, q)
    a = torch.linalg.vector_norm(p - q, dim=-1)
    b = torch.linalg.vector_norm(p + q, dim=-1)
    return _back(was_numpy, 4.0 * torch.atan2(torch.minimum(a, b), torch.maximum(a, b)))


def canonical_quaternion(q: ArrayT) -> ArrayT:
    """The representative with ``w >= 0`` (ties at ``w = 0`` keep their sign)."""
    was_numpy, (q,) = _to_torch(q)
    _check_last(q, 4, "q")
    return _back(was_numpy, torch.where(q[..., :1] < 0, -q, q))


def random_quaternion(
    *shape: int,
    generator: torch.Generator | None = None,
    dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
) -> Tensor:
    """Uniform rotations: normalised Gaussians in R^4, shape ``(*shape, 4)``."""
    g = torch.randn(*shape, 4, generator=generator, dtype=dtype, device=device)
    return g / torch.linalg.vector_norm(g, dim=-1, keepdim=True)


def quadratic_form(form, dim: int = 4, dtype: torch.dtype = torch.float64) -> Tensor:
    r"""The symmetric coefficients :math:`S_{cd}` of a homogeneous quadratic form
    :math:`f(q) = \sum_{cd} q_c q_d S_{cd}` (values of any shape ``F``), by polarisation:
    :math:`S_{cc} = f(e_c)` and :math:`S_{cd} = (f(e_c + e_d) - f(e_c) - f(e_d)) / 2`.

    ``form`` takes points ``(P, dim)`` to values ``(P, *F)``, as :func:`quaternion_to_matrix`
    (``F = (3, 3)``, the :math:`S_{cd}` of :math:`R(q)`) does; it is called twice. Returns
    ``(dim, dim, *F)``. The caller checks that ``form`` is quadratic where that is in doubt.
    """
    eye = torch.eye(dim, dtype=dtype)
    single = form(eye)  # (dim, *F)
    pairs = form((eye[:, None] + eye[None]).reshape(dim * dim, dim))
    pairs = pairs.reshape(dim, dim, *single.shape[1:])
    # on the diagonal f(2 e_c) = 4 f(e_c), so (4 f(e_c) - 2 f(e_c)) / 2 = f(e_c)
    return (pairs - single[:, None] - single[None]) / 2
