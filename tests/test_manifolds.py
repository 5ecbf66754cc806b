"""Tests of sbi_manifold.manifolds: geometry, validation messages and the geoopt bridge."""

import math

import geoopt
import pytest
import torch

from sbi_manifold.manifolds import Euclidean, Manifold, Product, Quaternion, Sphere
from sbi_manifold.rotations import axis_angle_to_quaternion, quaternion_multiply

MANIFOLDS = [
    Euclidean(3),
    Sphere(1),
    Sphere(2),
    Sphere(5),
    Quaternion(),
    Product(Euclidean(3), Quaternion()),
    Product(Sphere(2), Product(Euclidean(2), Quaternion())),
]


def _tangent(m: Manifold, x: torch.Tensor, max_norm: float) -> torch.Tensor:
    """Random tangent vectors at x whose norm on every factor is below max_norm."""
    if isinstance(m, Product):
        return m.join(
            [_tangent(f, p, max_norm) for f, p in zip(m.factors, m.split(x), strict=True)]
        )
    u = m.proju(x, torch.randn_like(x))
    n = u.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return u / n * max_norm * torch.rand_like(n)


@pytest.mark.parametrize("m", MANIFOLDS, ids=repr)
def test_expmap_logmap_are_inverse(m: Manifold) -> None:
    x = m.random(64, dtype=torch.float64)
    # Below pi / 2 on quaternions (logmap picks the nearer of +-y), below pi on spheres.
    u = _tangent(m, x, 1.4)
    y = m.expmap(x, u)
    m.check(y)
    torch.testing.assert_close(m.logmap(x, y), u, atol=1e-9, rtol=1e-7)
    torch.testing.assert_close(m.expmap(x, m.logmap(x, y)), y, atol=1e-9, rtol=1e-7)
    # Tangent vectors stay tangent; the distance is the geodesic length (twice it for rotations).
    torch.testing.assert_close(m.proju(x, u), u, atol=1e-12, rtol=0)


@pytest.mark.parametrize("m", MANIFOLDS, ids=repr)
def test_dist_properties(m: Manifold) -> None:
    x, y, z = (m.random(200, dtype=torch.float64) for _ in range(3))
    dxy, dyx = m.dist(x, y), m.dist(y, x)
    assert dxy.shape == (200,)
    torch.testing.assert_close(dxy, dyx)
    assert (dxy >= 0).all()
    assert torch.all(m.dist(x, x) < 1e-7)
    assert torch.all(m.dist(x, z) <= dxy + m.dist(y, z) + 1e-9)


@pytest.mark.parametrize("m", [Sphere(2), Sphere(5)], ids=repr)
def test_sphere_dist_is_norm_of_logmap(m: Sphere) -> None:
    x, y = m.random(100, dtype=torch.float64), m.random(100, dtype=torch.float64)
    torch.testing.assert_close(m.dist(x, y), m.logmap(x, y).norm(dim=-1))
    torch.testing.assert_close(m.dist(x, y), torch.arccos((x * y).sum(-1).clamp(-1, 1)))
    assert torch.all(m.dist(x, -x) > math.pi - 1e-7)


def test_quaternion_dist_is_rotation_angle() -> None:
    q = Quaternion()
    angles = torch.linspace(0.0, 2 * math.pi, 41, dtype=torch.float64)
    axis = torch.randn(41, 3, dtype=torch.float64)
    base = q.random(41, dtype=torch.float64)
    rotated = quaternion_multiply(base, axis_angle_to_quaternion(axis, angles))
    expected = torch.minimum(angles, 2 * math.pi - angles)
    torch.testing.assert_close(q.dist(base, rotated), expected, atol=1e-10, rtol=0)
    # Sign invariant in both arguments, and twice the norm of the logarithm.
    torch.testing.assert_close(q.dist(base, -rotated), expected, atol=1e-10, rtol=0)
    torch.testing.assert_close(q.dist(-base, rotated), expected, atol=1e-10, rtol=0)
    torch.testing.assert_close(2 * q.logmap(base, rotated).norm(dim=-1), expected)
    torch.testing.assert_close(q.logmap(base, rotated), q.logmap(base, -rotated))


@pytest.mark.parametrize("angle", [1e-3, 1e-4])
def test_quaternion_dist_accurate_near_zero_in_float32(angle: float) -> None:
    q = Quaternion()
    base = q.random(500, dtype=torch.float64)
    axis = torch.randn(500, 3, dtype=torch.float64)
    rotated = quaternion_multiply(
        base, axis_angle_to_quaternion(axis, torch.full((500,), angle, dtype=torch.float64))
    )
    a32, b32 = base.float(), rotated.float()
    err = (q.dist(a32, b32).double() - angle).abs().max()
    assert err < 2e-6, f"float32 rotation angle off by {err:.2e} at {angle} rad"
    # The arccos form that geoopt uses cannot resolve this (it bottoms out near 1e-2 rad).
    naive = 2 * geoopt.Sphere().dist(a32, b32).double()
    assert (naive - angle).abs().max() > 10 * err


def test_projx_and_proju() -> None:
    s = Sphere(3)
    v = torch.randn(50, 4) * 3
    x = s.projx(v)
    torch.testing.assert_close(x.norm(dim=-1), torch.ones(50))
    torch.testing.assert_close(s.projx(x), x)
    torch.testing.assert_close(x, v / v.norm(dim=-1, keepdim=True))
    u = s.proju(x, torch.randn(50, 4))
    assert (x * u).sum(-1).abs().max() < 1e-6
    torch.testing.assert_close(s.proju(x, u), u)
    # The zero vector has no nearest point: it goes to the first basis vector.
    torch.testing.assert_close(s.projx(torch.zeros(4)), torch.tensor([1.0, 0.0, 0.0, 0.0]))
    e = Euclidean(3)
    assert torch.equal(e.projx(v[:, :3]), v[:, :3]) and torch.equal(
        e.proju(v[:, :3], u[:, :3]), u[:, :3]
    )
    p = Product(Euclidean(3), Quaternion())
    h = p.projx(torch.randn(10, 7))
    assert torch.equal(h[:, :3], p.split(h)[0])
    torch.testing.assert_close(h[:, 3:].norm(dim=-1), torch.ones(10))
    g = p.proju(h, torch.ones(10, 7))
    torch.testing.assert_close(g[:, :3], torch.ones(10, 3))
    assert (g[:, 3:] * h[:, 3:]).sum(-1).abs().max() < 1e-6
    torch.testing.assert_close(p.retr(h, g * 0), h)
    p.check(p.retr(h, g))


def test_expmap_and_dist_gradients_finite_at_zero() -> None:
    q = Quaternion()
    x = q.random(5).requires_grad_(True)
    u = torch.zeros(5, 4, requires_grad=True)
    y = q.expmap(x, u)
    (q.dist(x, y).sum() + y.sum()).backward()
    assert torch.isfinite(x.grad).all() and torch.isfinite(u.grad).all()
    torch.testing.assert_close(y.detach(), x.detach())


def test_split_join_dims_factors() -> None:
    p = Product(Euclidean(3), Quaternion())
    assert p.D == 7 and p.dims == [3, 4] and p.factors == (Euclidean(3), Quaternion())
    assert Product([Euclidean(3), Quaternion()]) == p and hash(p) == hash(
        Product(Euclidean(3), Quaternion())
    )
    assert Sphere(3) != Quaternion() and repr(p) == "Product(Euclidean(3), Quaternion())"
    h = p.random(2, 5)
    assert h.shape == (2, 5, 7)
    parts = p.split(h)
    assert [t.shape[-1] for t in parts] == [3, 4]
    assert torch.equal(p.join(parts), h)
    nested = Product(Sphere(2), p)
    assert nested.D == 10 and nested.dims == [3, 7]
    assert Quaternion().dims == [4] and Quaternion().split(h[..., 3:])[0].shape == (2, 5, 4)


def test_random_is_reproducible_and_uniform() -> None:
    q = Quaternion()
    a = q.random(1000, generator=torch.Generator().manual_seed(3))
    b = q.random(1000, generator=torch.Generator().manual_seed(3))
    assert torch.equal(a, b)
    q.check(a)
    assert a.mean(0).abs().max() < 0.1
    assert Euclidean(2).random(3, 4).shape == (3, 4, 2)


def test_canonical_quaternion() -> None:
    q = Quaternion().random(100)
    c = Quaternion.canonical(q)
    assert (c[:, 0] >= 0).all()
    assert torch.all(Quaternion().dist(q, c) < 1e-3)


def test_check_messages() -> None:
    q = Quaternion()
    with pytest.raises(ValueError, match=r"last dimension 4 .*got shape \(3, 3\)"):
        q.check(torch.randn(3, 3))
    x = q.random(10)
    x[7] *= 1.02
    with pytest.raises(ValueError, match=r"unit vectors .*1 of 10 .*0\.02 at index \(7,\)"):
        q.check(x)
    x = q.random(4)
    x[2, 1] = float("nan")
    with pytest.raises(ValueError, match=r"non-finite .*index \(2,\)"):
        q.check(x)
    with pytest.raises(ValueError, match="must be a torch.Tensor"):
        q.check([1.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="must be a floating-point tensor .*torch.int64"):
        Sphere(2).check(torch.tensor([[0, 0, 1]]))
    p = Product(Euclidean(3), Quaternion())
    with pytest.raises(ValueError, match=r"theta\[\.\.\., 3:7\] must hold unit vectors"):
        p.check(torch.ones(2, 7), name="theta")
    with pytest.raises(ValueError, match="last dimension 7"):
        p.check(torch.ones(2, 6))
    p.check(p.random(3))
    Euclidean(2).check(torch.randn(4, 2))
    for bad in (0, -1, 2.5):
        with pytest.raises(ValueError, match="n must be"):
            Sphere(bad)
    with pytest.raises(ValueError, match="factors"):
        Product()


def test_to_geoopt_with_riemannian_adam() -> None:
    p = Product(Euclidean(3), Quaternion())
    gm = p.to_geoopt()
    assert isinstance(gm, geoopt.ProductManifold)
    assert isinstance(Quaternion().to_geoopt(), geoopt.Sphere)
    assert isinstance(Euclidean(3).to_geoopt(), geoopt.Euclidean)
    target = p.random(1)
    start = p.random(16)
    param = geoopt.ManifoldParameter(start.clone(), manifold=gm)
    opt = geoopt.optim.RiemannianAdam([param], lr=0.05)
    for _ in range(300):
        opt.zero_grad()
        # Sum over independent starts so that each keeps its own step size.
        loss = (p.dist(param, target) ** 2).sum()
        loss.backward()
        opt.step()
    final = param.detach()
    p.check(final)
    assert p.dist(final, target).max() < 0.05
    assert p.dist(start, target).min() > 0.05
