"""Rotation helpers: closed-form identities of quaternions and rotation matrices."""

import math

import numpy as np
import pytest
import torch

from sbi_manifold.rotations import (
    axis_angle_to_quaternion,
    canonical_quaternion,
    matrix_to_quaternion,
    quadratic_form,
    quaternion_apply,
    quaternion_conjugate,
    quaternion_multiply,
    quaternion_to_axis_angle,
    quaternion_to_matrix,
    random_quaternion,
    rotation_angle,
    rotation_vector_to_quaternion,
)

torch.set_num_threads(1)


def _q(n, seed=0):
    return random_quaternion(n, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)


def test_matrix_is_a_rotation_and_sign_invariant():
    q = _q(200)
    r = quaternion_to_matrix(q)
    eye = torch.eye(3, dtype=torch.float64).expand(200, 3, 3)
    torch.testing.assert_close(r @ r.transpose(-1, -2), eye)
    torch.testing.assert_close(torch.linalg.det(r), torch.ones(200, dtype=torch.float64))
    torch.testing.assert_close(quaternion_to_matrix(-q), r)


def test_known_rotations():
    # A quarter turn about z sends x to y; half a turn about x flips y and z.
    qz = axis_angle_to_quaternion(torch.tensor([0.0, 0.0, 2.0]), math.pi / 2)
    torch.testing.assert_close(qz, torch.tensor([math.sqrt(0.5), 0, 0, math.sqrt(0.5)]))
    torch.testing.assert_close(
        quaternion_apply(qz, torch.tensor([1.0, 0, 0])), torch.tensor([0.0, 1, 0])
    )
    qx = axis_angle_to_quaternion(torch.tensor([1.0, 0, 0]), math.pi)
    expected = torch.diag(torch.tensor([1.0, -1.0, -1.0]))
    torch.testing.assert_close(quaternion_to_matrix(qx), expected, atol=1e-6, rtol=0)


def test_hamilton_product_composes_rotations():
    p, q = _q(100, 1), _q(100, 2)
    torch.testing.assert_close(
        quaternion_to_matrix(quaternion_multiply(p, q)),
        quaternion_to_matrix(p) @ quaternion_to_matrix(q),
    )
    one = torch.tensor([1.0, 0, 0, 0], dtype=torch.float64)
    torch.testing.assert_close(quaternion_multiply(q, quaternion_conjugate(q)), one.expand(100, 4))
    # Not commutative: i j = k, j i = -k.
    i, j = torch.tensor([0.0, 1, 0, 0]), torch.tensor([0.0, 0, 1, 0])
    assert quaternion_multiply(i, j).tolist() == [0, 0, 0, 1]
    assert quaternion_multiply(j, i).tolist() == [0, 0, 0, -1]


def test_apply_matches_the_matrix():
    q = _q(50, 3)
    v = torch.randn(50, 3, dtype=torch.float64)
    torch.testing.assert_close(
        quaternion_apply(q, v), (quaternion_to_matrix(q) @ v[..., None])[..., 0]
    )


def test_matrix_round_trip_and_canonical_sign():
    q = _q(500, 4)
    back = matrix_to_quaternion(quaternion_to_matrix(q))
    torch.testing.assert_close(back, canonical_quaternion(q))
    assert (back[:, 0] >= 0).all()
    # Pivots other than w: rotations by pi about each axis have w = 0.
    for axis in torch.eye(3, dtype=torch.float64):
        q_pi = axis_angle_to_quaternion(axis, math.pi)
        assert rotation_angle(matrix_to_quaternion(quaternion_to_matrix(q_pi)), q_pi) < 1e-6


def test_axis_angle_round_trip_and_rotation_angle():
    axis = torch.nn.functional.normalize(torch.randn(100, 3, dtype=torch.float64), dim=-1)
    angle = torch.rand(100, dtype=torch.float64) * math.pi
    q = axis_angle_to_quaternion(axis, angle)
    a2, ang2 = quaternion_to_axis_angle(q)
    torch.testing.assert_close(ang2, angle)
    torch.testing.assert_close(a2, axis)
    one = torch.tensor([1.0, 0, 0, 0], dtype=torch.float64)
    torch.testing.assert_close(rotation_angle(q, one), angle)
    torch.testing.assert_close(rotation_angle(-q, one), angle)
    omega = axis * angle[:, None]
    torch.testing.assert_close(rotation_vector_to_quaternion(omega), q)
    torch.testing.assert_close(
        rotation_vector_to_quaternion(torch.zeros(2, 3)), one.float().expand(2, 4)
    )


def test_numpy_in_numpy_out():
    q = _q(10, 5).numpy()
    r = quaternion_to_matrix(q)
    assert isinstance(r, np.ndarray) and r.dtype == np.float64
    np.testing.assert_allclose(r, quaternion_to_matrix(torch.from_numpy(q)).numpy())
    assert isinstance(quaternion_multiply(q, q), np.ndarray)


def test_bad_shapes_are_named():
    with pytest.raises(ValueError, match="q must have shape"):
        quaternion_to_matrix(torch.zeros(3))
    with pytest.raises(ValueError, match="matrix must have shape"):
        matrix_to_quaternion(torch.zeros(4, 4))
    with pytest.raises(ValueError, match="axis must be non-zero"):
        axis_angle_to_quaternion(torch.zeros(3), 1.0)


def test_quadratic_form_recovers_the_rotation_matrix_and_an_outer_product():
    forms = quadratic_form(quaternion_to_matrix)  # (4, 4, 3, 3)
    assert forms.shape == (4, 4, 3, 3)
    torch.testing.assert_close(forms, forms.transpose(0, 1))  # symmetric in (c, d)
    q = torch.randn(50, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    rebuilt = torch.einsum("pc,pd,cdij->pij", q, q, forms)  # also off the unit sphere
    torch.testing.assert_close(rebuilt, quaternion_to_matrix(q))
    weights = torch.arange(9.0, dtype=torch.float64).reshape(3, 3)
    outer = quadratic_form(lambda x: torch.einsum("pi,ij,pj->p", x, weights, x), 3)
    torch.testing.assert_close(outer, (weights + weights.T) / 2)
