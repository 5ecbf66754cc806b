"""Tests of sbi_manifold.distributions against closed forms and an independent implementation."""

import math

import power_spherical
import pytest
import torch
from scipy import stats
from torch.distributions import Independent, Normal

from sbi_manifold.distributions import (
    ConditionalPrior,
    HypersphericalUniform,
    PowerSpherical,
    PowerSphericalMixture,
    ProductDistribution,
    UniformBox,
    as_conditional,
    check_conditional_prior,
    is_conditional_prior,
    power_spherical_log_normalizer,
)
from sbi_manifold.manifolds import Euclidean, Product, Quaternion, Sphere


def _unit(*shape: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    g = torch.randn(*shape, dtype=dtype)
    return g / g.norm(dim=-1, keepdim=True)


def _log_area(d: int) -> float:
    return math.log(2.0) + 0.5 * d * math.log(math.pi) - math.lgamma(0.5 * d)


def _closed_form_log_normalizer(kappa: float, d: int) -> float:
    """log C of C (1 + t)^kappa: -( (a + b) log 2 + b log pi + lgamma(a) - lgamma(a + b) )."""
    b = (d - 1) / 2
    a = b + kappa
    return -((a + b) * math.log(2) + b * math.log(math.pi) + math.lgamma(a) - math.lgamma(a + b))


def _tangential(x: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
    return g - (g * x).sum(-1, keepdim=True) * x


# ---- normalisation ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "make",
    [
        lambda: PowerSpherical(torch.tensor([0.0, 0.6, 0.8]), 5.0),
        lambda: PowerSpherical(_unit(4), 3.0),
        lambda: PowerSphericalMixture(
            _unit(3, 3), torch.tensor([2.0, 8.0, 4.0]), torch.tensor([0.2, 0.5, 0.3])
        ),
        lambda: PowerSphericalMixture(_unit(5, 4), 8.0, antipodal=True),
        lambda: HypersphericalUniform(4),
    ],
    ids=["ps-S2", "ps-S3", "mix-S2", "antipodal-S3", "uniform-S3"],
)
def test_density_integrates_to_one(make) -> None:
    dist = make()
    d = dist.event_shape[0]
    # Quasi-Monte Carlo (scrambled Sobol points pushed onto the sphere): with 2^16 points the
    # error is about 1e-5, so the 1e-3 tolerance leaves no room for a wrong normaliser.
    x = _sobol_sphere(d, 2**16)
    integral = (_to64(dist).log_prob(x) + _log_area(d)).exp().mean()
    assert abs(float(integral) - 1.0) < 1e-3, f"integral {float(integral):.5f}"


def _sobol_sphere(d: int, n: int) -> torch.Tensor:
    """n quasi-random points, uniform on S^(d-1), float64."""
    u = torch.quasirandom.SobolEngine(d, scramble=True, seed=0).draw(n, dtype=torch.float64)
    g = math.sqrt(2.0) * torch.erfinv(2.0 * u.clamp(1e-12, 1.0 - 1e-12) - 1.0)
    return g / g.norm(dim=-1, keepdim=True)


def _to64(dist):
    if isinstance(dist, PowerSpherical):
        return PowerSpherical(dist.loc.double(), dist.concentration.double())
    if isinstance(dist, PowerSphericalMixture):
        return PowerSphericalMixture(
            dist.locs.double(), dist.concentration.double(), dist.weights.double(), dist.antipodal
        )
    return HypersphericalUniform(dist.dim, dtype=torch.float64)


@pytest.mark.parametrize("d", [2, 3, 4, 6, 10])
def test_log_normalizer_closed_form_over_the_range(d: int) -> None:
    kappas = torch.tensor([0.0, 1e-3, 0.5, 1.0, 8.0, 100.0, 1e3, 1e4], dtype=torch.float64)
    ours = power_spherical_log_normalizer(kappas, d)
    ref = torch.tensor(
        [_closed_form_log_normalizer(float(k), d) for k in kappas], dtype=torch.float64
    )
    torch.testing.assert_close(ours, ref, rtol=1e-12, atol=1e-10)
    # float32 input: still finite and accurate to float32 resolution of the value.
    ours32 = power_spherical_log_normalizer(kappas.float(), d)
    assert torch.isfinite(ours32).all()
    torch.testing.assert_close(ours32.double(), ref, rtol=1e-6, atol=1e-5)
    torch.testing.assert_close(ours[0], torch.tensor(-_log_area(d), dtype=torch.float64))


# ---- samples agree with the density -------------------------------------------------------------


@pytest.mark.parametrize(
    ("d", "kappa"), [(2, 0.0), (2, 3.0), (3, 1.0), (4, 8.0), (10, 50.0), (3, 1e4)]
)
def test_samples_match_law_of_t(d: int, kappa: float) -> None:
    loc = _unit(d)
    x = PowerSpherical(loc, kappa).sample((4000,))
    PowerSpherical(loc, kappa).manifold.check(x)
    z = ((1 + x.double() @ loc.double()) / 2).clamp(0, 1)
    a, b = (d - 1) / 2 + kappa, (d - 1) / 2
    law = stats.beta(a, b)
    assert abs(float(z.mean()) - law.mean()) < 5 * law.std() / math.sqrt(4000)
    assert stats.kstest(z.numpy(), law.cdf).pvalue > 1e-3
    # The orthogonal part is isotropic: the sample mean is E[t] loc.
    mean = PowerSpherical(loc, kappa).mean
    assert (x.mean(0) - mean).abs().max() < 5 / math.sqrt(4000)


def test_mixture_samples_match_density() -> None:
    locs = torch.eye(3)
    weights = torch.tensor([0.5, 0.3, 0.2])
    mix = PowerSphericalMixture(locs, 30.0, weights)
    x = mix.sample((6000,))
    nearest = (x @ locs.T).argmax(-1)
    freq = torch.bincount(nearest, minlength=3).float() / 6000
    assert (freq - weights).abs().max() < 0.03
    anti = PowerSphericalMixture(locs, 30.0, weights, antipodal=True).sample((6000,))
    sign = torch.sign((anti @ locs.T).gather(-1, (anti @ locs.T).abs().argmax(-1, keepdim=True)))
    assert abs(float((sign > 0).float().mean()) - 0.5) < 0.03
    torch.testing.assert_close(x.mean(0), mix.mean, atol=0.03, rtol=0)
    torch.testing.assert_close(x.var(0), mix.variance, atol=0.03, rtol=0)


def test_entropy_mean_variance_against_monte_carlo() -> None:
    dist = PowerSpherical(_unit(4), 6.0)
    x = dist.sample((20000,))
    torch.testing.assert_close(-dist.log_prob(x).mean(), dist.entropy(), atol=0.03, rtol=0)
    torch.testing.assert_close(x.mean(0), dist.mean, atol=0.02, rtol=0)
    torch.testing.assert_close(x.var(0), dist.variance, atol=0.02, rtol=0)
    torch.testing.assert_close(
        PowerSpherical(_unit(3), 0.0).entropy(), torch.tensor(_log_area(3)), atol=1e-6, rtol=0
    )


def test_rsample_is_reparameterised() -> None:
    loc = _unit(3).requires_grad_(True)
    kappa = torch.tensor(4.0, requires_grad=True)
    x = PowerSpherical(loc, kappa).rsample((500,))
    (x @ torch.tensor([1.0, 2.0, 3.0])).mean().backward()
    assert torch.isfinite(loc.grad).all() and loc.grad.abs().sum() > 0
    assert torch.isfinite(kappa.grad) and kappa.grad.abs() > 0
    # loc = e_1 exactly (the Householder reflection degenerates to the identity).
    e1 = torch.tensor([1.0, 0.0, 0.0])
    assert (PowerSpherical(e1, 100.0).sample((100,)) @ e1).min() > 0.8


# ---- agreement with an independent implementation ---------------------------------------------


@pytest.mark.parametrize("d", [3, 4, 10])
@pytest.mark.parametrize("kappa", [0.5, 8.0, 100.0])
def test_log_prob_matches_power_spherical_package(d: int, kappa: float) -> None:
    loc = _unit(d, dtype=torch.float64)
    x = torch.cat([_unit(50, d, dtype=torch.float64), PowerSpherical(loc, kappa).sample((50,))])
    ref = power_spherical.PowerSpherical(loc, torch.tensor(kappa, dtype=torch.float64))
    torch.testing.assert_close(PowerSpherical(loc, kappa).log_prob(x), ref.log_prob(x))
    # Riemannian gradients agree too (ambient gradients may differ along the normal).
    xa = x.clone().requires_grad_(True)
    xb = x.clone().requires_grad_(True)
    PowerSpherical(loc, kappa).log_prob(xa).sum().backward()
    ref.log_prob(xb).sum().backward()
    torch.testing.assert_close(_tangential(x, xa.grad), _tangential(x, xb.grad))


def test_high_concentration_float32_accuracy() -> None:
    loc64 = _unit(4, dtype=torch.float64)
    x64 = PowerSpherical(loc64, 1e4).sample((200,))
    x32 = x64.float() / x64.float().norm(dim=-1, keepdim=True)
    loc32 = loc64.float()
    ours = PowerSpherical(loc32, 1e4).log_prob(x32).double()
    # Reference: the same float32 points, evaluated in float64 with the closed form.
    t = x32.double() @ loc32.double() / (x32.double().norm(dim=-1) * loc32.double().norm())
    ref = _closed_form_log_normalizer(1e4, 4) + 1e4 * torch.log1p(t)
    assert (ours - ref).abs().max() < 1e-2
    assert torch.isfinite(ours).all()


# ---- antipodal symmetry and finite gradients ---------------------------------------------------


def test_antipodal_symmetry_is_exact() -> None:
    locs = _unit(20, 4)
    mix = PowerSphericalMixture(locs, 8.0, antipodal=True)
    q = torch.cat([_unit(1000, 4), locs, -locs, mix.sample((200,))])
    assert torch.equal(mix.log_prob(q), mix.log_prob(-q))
    batched = PowerSphericalMixture(_unit(3, 20, 4), torch.tensor(8.0), antipodal=True)
    qb = _unit(7, 3, 4)
    assert torch.equal(batched.log_prob(qb), batched.log_prob(-qb))
    # Without antipodal=True the density is not symmetric.
    plain = PowerSphericalMixture(locs, 8.0)
    assert not torch.allclose(plain.log_prob(q), plain.log_prob(-q))


@pytest.mark.parametrize("kappa", [0.0, 8.0, 1e4])
def test_gradients_finite_at_antipodes(kappa: float) -> None:
    locs = _unit(5, 4)
    for antipodal in (False, True):
        mix = PowerSphericalMixture(locs, torch.full((5,), kappa), antipodal=antipodal)
        for points in (locs, -locs):
            x = points.clone().requires_grad_(True)
            lp = mix.log_prob(x)
            lp.sum().backward()
            assert torch.isfinite(lp).all() and torch.isfinite(x.grad).all()
    # The value at -nu is right: a single PS has density 0 there, the mixture keeps the rest.
    single = PowerSpherical(locs[0], 8.0)
    x = (-locs[0]).clone().requires_grad_(True)
    lp = single.log_prob(x)
    lp.backward()
    assert lp == -math.inf and torch.isfinite(x.grad).all()
    two = PowerSphericalMixture(
        locs[:2].double(), 8.0, torch.tensor([0.5, 0.5], dtype=torch.float64)
    )
    ref = math.log(0.5) + PowerSpherical(locs[1].double(), 8.0).log_prob(-locs[0].double())
    torch.testing.assert_close(two.log_prob(-locs[0].double()), ref)


def test_gradients_finite_at_high_concentration() -> None:
    loc = _unit(4).requires_grad_(True)
    kappa = torch.tensor(1e4, requires_grad=True)
    x = PowerSpherical(loc.detach(), 1e4).sample((100,)).requires_grad_(True)
    lp = PowerSpherical(loc, kappa).log_prob(x)
    lp.sum().backward()
    for g in (x.grad, loc.grad, kappa.grad):
        assert torch.isfinite(g).all()
    mix = PowerSphericalMixture(_unit(20, 4), 1e4, antipodal=True)
    q = _unit(100, 4).requires_grad_(True)
    mix.log_prob(q).sum().backward()
    assert torch.isfinite(q.grad).all()


# ---- shapes ------------------------------------------------------------------------------------


def test_batch_and_sample_shapes() -> None:
    ps = PowerSpherical(_unit(2, 3, 4), torch.tensor([1.0, 2.0, 3.0]))
    assert ps.batch_shape == (2, 3) and ps.event_shape == (4,)
    x = ps.sample((5,))
    assert x.shape == (5, 2, 3, 4) and ps.log_prob(x).shape == (5, 2, 3)
    assert ps.log_prob(_unit(4)).shape == (2, 3)
    assert ps.expand((7, 2, 3)).sample().shape == (7, 2, 3, 4)
    assert ps.mean.shape == (2, 3, 4) and ps.entropy().shape == (2, 3)
    mix = PowerSphericalMixture(_unit(2, 6, 4), 8.0, antipodal=True)
    assert mix.batch_shape == (2,) and mix.sample((3,)).shape == (3, 2, 4)
    assert mix.log_prob(_unit(3, 2, 4)).shape == (3, 2)
    assert mix.expand((5, 2)).log_prob(_unit(5, 2, 4)).shape == (5, 2)
    assert PowerSphericalMixture(_unit(6, 4), 8.0).sample().shape == (4,)
    u = HypersphericalUniform(3, batch_shape=(2,))
    assert u.sample((4,)).shape == (4, 2, 3) and u.log_prob(_unit(4, 2, 3)).shape == (4, 2)
    box = UniformBox(torch.zeros(2, 3), torch.ones(2, 3))
    assert box.batch_shape == (2,) and box.sample((4,)).shape == (4, 2, 3)


# ---- uniforms ----------------------------------------------------------------------------------


def test_hyperspherical_uniform() -> None:
    for d in (2, 3, 4):
        u = HypersphericalUniform(d)
        x = u.sample((3000,))
        Sphere(d - 1).check(x)
        torch.testing.assert_close(u.log_prob(x), torch.full((3000,), -_log_area(d)))
        assert x.mean(0).abs().max() < 0.06
    torch.testing.assert_close(
        HypersphericalUniform(3).log_prob(_unit(3)), torch.tensor(-math.log(4 * math.pi))
    )
    assert HypersphericalUniform(4).manifold == Sphere(3)


def test_uniform_box_bijection_and_density() -> None:
    low, high = torch.tensor([-0.1, 0.0, 0.02]), torch.tensor([0.1, 0.05, 0.2])
    box = UniformBox(low, high)
    x = box.sample((5000,))
    assert ((x >= low) & (x <= high)).all()
    u = box.to_unit(x)
    assert u.min() >= -1 and u.max() <= 1 and u.mean(0).abs().max() < 0.05
    torch.testing.assert_close(box.from_unit(u), x)
    torch.testing.assert_close(box.from_unit(-torch.ones(3)), low)
    torch.testing.assert_close(box.from_unit(torch.ones(3)), high)
    expected = -torch.log(high - low).sum()
    torch.testing.assert_close(box.log_prob(x), expected.expand(5000))
    outside = torch.tensor([0.0, 0.1, 0.1])
    assert UniformBox(low, high, validate_args=False).log_prob(outside) == -math.inf
    torch.testing.assert_close(box.entropy(), -expected)
    torch.testing.assert_close(x.mean(0), box.mean, atol=0.01, rtol=0)
    assert box.manifold == Euclidean(3)
    y = x[:3].clone().requires_grad_(True)
    box.log_prob(y).sum().backward()
    assert torch.equal(y.grad, torch.zeros_like(y))


# ---- products and conditional priors -----------------------------------------------------------


def test_product_distribution() -> None:
    box = UniformBox(-torch.ones(3), torch.ones(3))
    mix = PowerSphericalMixture(_unit(4, 4), 8.0, antipodal=True)
    prior = ProductDistribution([box, mix])
    assert prior.event_shape == (7,) and prior.manifold == Product(Euclidean(3), Quaternion())
    h = prior.sample((100,))
    assert h.shape == (100, 7)
    prior.manifold.check(h)
    torch.testing.assert_close(prior.log_prob(h), box.log_prob(h[:, :3]) + mix.log_prob(h[:, 3:]))
    assert prior.support.check(h).all() and not prior.support.check(h * 2).any()
    assert not prior.has_rsample
    assert prior.mean.shape == (7,) and prior.variance.shape == (7,)
    rs = ProductDistribution([box, PowerSpherical(_unit(3), 2.0)])
    assert rs.has_rsample and rs.rsample((2,)).shape == (2, 6)
    assert rs.manifold == Product(Euclidean(3), Sphere(2))
    # Any torch distribution with a 1-D event; batches broadcast.
    gauss = Independent(Normal(torch.zeros(2), torch.ones(2)), 1)
    batched = ProductDistribution([gauss, UniformBox(torch.zeros(5, 3), torch.ones(5, 3))])
    assert batched.batch_shape == (5,) and batched.sample((2,)).shape == (2, 5, 5)
    assert batched.log_prob(batched.sample()).shape == (5,)
    assert batched.expand((4, 5)).sample().shape == (4, 5, 5)
    assert batched.manifold == Product(Euclidean(2), Euclidean(3))


def test_conditional_prior_protocol() -> None:
    orientation = PowerSphericalMixture(_unit(20, 4), 8.0, antipodal=True)

    def grasp_prior(bbox: torch.Tensor) -> ProductDistribution:
        box = UniformBox(bbox[:, 0], bbox[:, 1])
        return ProductDistribution([box, orientation.expand((bbox.shape[0],))])

    low = torch.rand(6, 3)
    bbox = torch.stack([low, low + 0.1 + torch.rand(6, 3)], 1)
    assert isinstance(grasp_prior, ConditionalPrior) and is_conditional_prior(grasp_prior)
    assert not is_conditional_prior(orientation)
    dist = check_conditional_prior(grasp_prior, bbox)
    h = dist.sample()
    assert h.shape == (6, 7) and dist.log_prob(h).shape == (6,)
    assert ((h[:, :3] >= bbox[:, 0]) & (h[:, :3] <= bbox[:, 1])).all()
    assert dist.sample((10,)).shape == (10, 6, 7)
    constant = as_conditional(orientation)
    assert check_conditional_prior(constant, bbox).batch_shape == (6,)
    assert as_conditional(grasp_prior) is grasp_prior
    with pytest.raises(ValueError, match="batch_shape"):
        check_conditional_prior(lambda c: orientation, bbox)


# ---- validation and bad input ------------------------------------------------------------------


def test_validate_args_on_points() -> None:
    ps = PowerSpherical(_unit(3), 2.0, validate_args=True)
    with pytest.raises(ValueError, match="value"):
        ps.log_prob(torch.tensor([1.0, 1.0, 0.0]))
    # without validation a point off the sphere has density zero, not the formula's number
    unchecked = PowerSpherical(_unit(3), 2.0, validate_args=False)
    assert unchecked.log_prob(torch.ones(3)) == -math.inf
    assert torch.isfinite(unchecked.log_prob(_unit(3)))
    for dist in (
        PowerSphericalMixture(_unit(2, 4), 1.0, validate_args=True),
        HypersphericalUniform(4, validate_args=True),
        ProductDistribution(
            [UniformBox(torch.zeros(2), torch.ones(2)), HypersphericalUniform(4)],
            validate_args=True,
        ),
    ):
        with pytest.raises(ValueError, match="within the support"):
            dist.log_prob(torch.full(dist.event_shape, 0.9))
    with pytest.raises(ValueError, match="within the support"):
        UniformBox(torch.zeros(2), torch.ones(2), validate_args=True).log_prob(
            torch.tensor([2.0, 0.5])
        )


def test_parameters_checked_even_when_torch_default_is_off() -> None:
    # Importing sbi imports zuko, which switches torch's global default off.
    from torch.distributions import Distribution

    previous = Distribution._validate_args
    Distribution.set_default_validate_args(False)
    try:
        with pytest.raises(ValueError, match="loc"):
            PowerSpherical(torch.tensor([1.0, 1.0]), 1.0)
        with pytest.raises(ValueError, match="weights"):
            PowerSphericalMixture(torch.eye(2), 1.0, torch.tensor([0.7, 0.7]))
        # Points are checked too; validate_args=False skips the parameters' check and gives
        # points off the sphere no density instead of an error.
        with pytest.raises(ValueError, match="support"):
            PowerSpherical(torch.tensor([1.0, 0.0]), 1.0).log_prob(torch.ones(2))
        free = PowerSpherical(torch.tensor([1.0, 0.0]), 1.0, validate_args=False)
        assert free.log_prob(torch.ones(2)) == -math.inf
        PowerSpherical(torch.tensor([1.0, 1.0]), -1.0, validate_args=False)
    finally:
        Distribution.set_default_validate_args(previous)


@pytest.mark.parametrize(
    ("build", "name"),
    [
        (lambda: PowerSpherical(torch.tensor(1.0), 1.0), "loc"),
        (lambda: PowerSpherical(torch.tensor([1.0]), 1.0), "loc"),
        (lambda: PowerSpherical([1.0, 0.0], 1.0), "loc"),
        (lambda: PowerSpherical(torch.tensor([1.0, 1.0, 0.0]), 1.0), "loc"),
        (lambda: PowerSpherical(torch.tensor([1.0, 0.0]), -1.0), "concentration"),
        (lambda: PowerSpherical(torch.tensor([1.0, 0.0]), float("nan")), "concentration"),
        (lambda: PowerSpherical(torch.eye(2), torch.ones(3)), "concentration"),
        (lambda: PowerSphericalMixture(torch.tensor([1.0, 0.0]), 1.0), "locs"),
        (lambda: PowerSphericalMixture(torch.ones(2, 3), 1.0), "locs"),
        (lambda: PowerSphericalMixture(torch.eye(3), -2.0), "concentration"),
        (lambda: PowerSphericalMixture(torch.eye(3), torch.ones(4)), "concentration"),
        (
            lambda: PowerSphericalMixture(torch.eye(3), 1.0, torch.tensor([0.5, 0.2, 0.2])),
            "weights",
        ),
        (
            lambda: PowerSphericalMixture(torch.eye(3), 1.0, torch.tensor([1.5, -0.5, 0.0])),
            "weights",
        ),
        (lambda: PowerSphericalMixture(torch.eye(3), 1.0, torch.tensor([0.5, 0.5])), "weights"),
        (lambda: PowerSphericalMixture(torch.eye(3), 1.0, torch.tensor(1.0)), "weights"),
        (lambda: HypersphericalUniform(1), "dim"),
        (lambda: HypersphericalUniform(3.0), "dim"),
        (lambda: UniformBox(torch.tensor(0.0), torch.tensor(1.0)), "low"),
        (lambda: UniformBox(torch.zeros(3), torch.ones(2)), "low"),
        (lambda: UniformBox(torch.zeros(3), torch.tensor([1.0, 0.0, 1.0])), "high"),
        (lambda: ProductDistribution([]), "distributions"),
        (lambda: ProductDistribution(HypersphericalUniform(3)), "distributions"),
        (lambda: ProductDistribution([Normal(0.0, 1.0)]), r"distributions\[0\]"),
        (lambda: ProductDistribution([HypersphericalUniform(3), "x"]), r"distributions\[1\]"),
        (
            lambda: ProductDistribution(
                [
                    UniformBox(torch.zeros(2, 3), torch.ones(2, 3)),
                    HypersphericalUniform(3, batch_shape=(3,)),
                ]
            ),
            "batch shapes",
        ),
        (
            lambda: ProductDistribution([HypersphericalUniform(3)], manifold=Product(Euclidean(2))),
            "manifold",
        ),
    ],
)
def test_bad_input_names_the_argument(build, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        build()


def test_points_off_the_manifold_raise_after_importing_sbi() -> None:
    import sbi.inference  # noqa: F401  (switches torch's argument validation off process-wide)
    from torch.distributions import Distribution

    # Other imports (pyro) may switch it back on: set it as sbi leaves it.
    previous = Distribution._validate_args
    Distribution.set_default_validate_args(False)
    try:
        _check_points_raise()
    finally:
        Distribution.set_default_validate_args(previous)


def _check_points_raise() -> None:
    q = _unit(5, 4)
    mix = PowerSphericalMixture(_unit(20, 4), 8.0, antipodal=True)
    assert torch.isfinite(mix.log_prob(q)).all()
    for dist, bad in [
        (mix, 3.0 * q),
        (PowerSpherical(_unit(4), 2.0), 3.0 * q),
        (HypersphericalUniform(4), 3.0 * q),
        (UniformBox(-torch.ones(2), torch.ones(2)), torch.full((5, 2), 3.0)),
        (
            ProductDistribution([UniformBox(-torch.ones(3), torch.ones(3)), mix]),
            torch.cat([torch.zeros(5, 3), 3.0 * q], -1),
        ),
    ]:
        with pytest.raises(ValueError, match="support"):
            dist.log_prob(bad)


# ---- one-pass value and gradient (the MAP's inner loop) ----------------------------------------


@pytest.mark.parametrize("antipodal", [True, False])
@pytest.mark.parametrize("kappa", [0.0, 0.5, 1.0, 8.0, "mixed", 60.0, 1e3])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_one_pass_mixture_matches_the_component_form(antipodal, kappa, dtype) -> None:
    """Value and Riemannian gradient of the one-pass density (power form for antipodal
    mixtures with 1 <= kappa <= 60, logarithms otherwise) against autograd through the
    component densities, at random points, at the modes and at the antipodes."""
    torch.manual_seed(0)
    locs = _unit(20, 4, dtype=dtype)
    weights = torch.rand(20, dtype=dtype)
    weights = weights / weights.sum()
    k = torch.linspace(1.0, 50.0, 20, dtype=dtype) if kappa == "mixed" else float(kappa)
    mix = PowerSphericalMixture(locs, k, weights, antipodal=antipodal)
    power = antipodal and kappa in (1.0, 8.0, "mixed", 60.0)
    assert (mix._power_constants(dtype) is not None) == power
    x = torch.cat([_unit(300, 4, dtype=dtype), locs, -locs, mix.sample((100,)).to(dtype)])
    x = x / x.norm(dim=-1, keepdim=True)
    xa, xb = x.clone().requires_grad_(True), x.clone().requires_grad_(True)
    lp = mix.log_prob(xa)
    lp.sum().backward()
    ref = torch.logsumexp(torch.log(mix.weights) + mix.component_log_prob(xb), -1)
    ref.sum().backward()
    assert torch.equal(torch.isfinite(lp), torch.isfinite(ref)) and torch.isfinite(xa.grad).all()
    fin = torch.isfinite(ref)
    scale = 1.0 if kappa != 1e3 else 1e3
    tol = (1e-5 if dtype == torch.float32 else 1e-12) * scale
    # At x = nu a half with kappa < 1 is (1 - t)^kappa with 1 - t ~ eps instead of exactly 0.
    val_tol = tol if dtype == torch.float32 or kappa != 0.5 else 1e-9
    torch.testing.assert_close(lp[fin], ref[fin], atol=val_tol, rtol=0)
    # Riemannian gradients away from the modes and antipodes (kappa < 1 is singular there).
    rows = torch.cat([torch.arange(300), torch.arange(340, 440)])
    ga, gb = _tangential(x, xa.grad)[rows], _tangential(x, xb.grad)[rows]
    torch.testing.assert_close(ga, gb, atol=tol * 30, rtol=1e-4 if dtype == torch.float32 else 0)
    if antipodal:
        assert torch.equal(mix.log_prob(x), mix.log_prob(-x))


def _graph_size(t: torch.Tensor) -> int:
    """Number of autograd nodes behind t."""
    seen, todo = set(), [t.grad_fn]
    while todo:
        node = todo.pop()
        if node is None or node in seen:
            continue
        seen.add(node)
        todo.extend(n for n, _ in node.next_functions)
    return len(seen)


def test_one_pass_paths_are_taken_only_for_constant_parameters() -> None:
    """A mixture whose parameters need gradients goes through autograd (and gets them); a prior
    gets one autograd node for its value and gradient."""
    locs = _unit(5, 4).requires_grad_(True)
    mix = PowerSphericalMixture(locs, 8.0, antipodal=True)
    mix.log_prob(_unit(7, 4)).sum().backward()
    assert locs.grad is not None and locs.grad.abs().sum() > 0
    prior = ProductDistribution(
        [
            UniformBox(-torch.ones(3), torch.ones(3)),
            PowerSphericalMixture(_unit(5, 4), 8.0, antipodal=True),
        ]
    )
    theta = prior.sample((6,)).requires_grad_(True)
    lp = prior.log_prob(theta)
    assert _graph_size(lp) <= 6  # a handful of nodes, not the ~30 of the tensor expressions
    (grad,) = torch.autograd.grad(lp.sum(), theta)
    assert torch.equal(grad[:, :3], torch.zeros(6, 3)) and grad[:, 3:].abs().sum() > 0
    parts = prior.distributions
    ref = theta.detach().clone().requires_grad_(True)
    total = parts[0].log_prob(ref[:, :3]) + torch.logsumexp(
        torch.log(parts[1].weights) + parts[1].component_log_prob(ref[:, 3:]), -1
    )
    (ref_grad,) = torch.autograd.grad(total.sum(), ref)
    torch.testing.assert_close(lp, total, atol=1e-5, rtol=0)
    q = theta.detach()[:, 3:]
    torch.testing.assert_close(
        _tangential(q, grad[:, 3:]), _tangential(q, ref_grad[:, 3:]), atol=1e-5, rtol=1e-4
    )
    # Under no_grad no node is made; outside the box the density is -inf, NaN is outside too.
    with torch.no_grad():
        assert prior.log_prob(theta).grad_fn is None
    box = UniformBox(-torch.ones(2), torch.ones(2), validate_args=False)
    pts = torch.tensor([[1.0, -1.0], [1.0001, 0.0], [float("nan"), 0.0]], requires_grad=True)
    lp_box = box.log_prob(pts)
    assert lp_box[0] == -math.log(4.0) and lp_box[1:].eq(-math.inf).all()
    (g,) = torch.autograd.grad(lp_box[0], pts)
    assert torch.equal(g, torch.zeros(3, 2))


def test_one_pass_density_refuses_second_derivatives() -> None:
    mix = PowerSphericalMixture(_unit(5, 4), 8.0, antipodal=True)
    q = _unit(3, 4).requires_grad_(True)
    (g,) = torch.autograd.grad(mix.log_prob(q).sum(), q)  # a first derivative is fine
    assert torch.isfinite(g).all() and g.abs().sum() > 0
    with pytest.raises(RuntimeError, match="differentiable once"):  # not a Hessian of zeros
        torch.autograd.grad(mix.log_prob(q).sum(), q, create_graph=True)
    with pytest.raises(RuntimeError, match="differentiable once"):
        torch.autograd.functional.hessian(lambda p: mix.log_prob(p), q[0].detach())
    w = torch.ones(3, requires_grad=True)  # also where the incoming gradient carries a graph
    with pytest.raises(RuntimeError, match="differentiable once"):
        torch.autograd.grad((w * mix.log_prob(q)).sum(), q, create_graph=True)
    # the copy the message points to: parameters requiring a gradient take the autograd path,
    # whose gradient has the fused one's tangential part and whose Hessian is there
    slow = PowerSphericalMixture(mix.locs.clone().requires_grad_(True), 8.0, antipodal=True)
    (g_slow,) = torch.autograd.grad(slow.log_prob(q).sum(), q, create_graph=True)
    tangential = lambda v: v - (v * q).sum(-1, keepdim=True) * q  # noqa: E731
    torch.testing.assert_close(tangential(g_slow), tangential(g).detach(), atol=1e-4, rtol=1e-4)
    hessian = torch.autograd.functional.hessian(lambda p: slow.log_prob(p), q[0].detach())
    assert hessian.shape == (4, 4) and torch.isfinite(hessian).all() and hessian.abs().sum() > 0
    # a constant density has zero derivatives of every order: nothing to refuse
    box = UniformBox(torch.zeros(3), torch.ones(3))
    x = torch.full((3,), 0.5, requires_grad=True)
    (g,) = torch.autograd.grad(box.log_prob(x), x, create_graph=True)
    assert torch.equal(g, torch.zeros(3))


@pytest.mark.parametrize("prior_dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("antipodal", [True, False])
def test_a_point_of_the_other_dtype_is_promoted_alone_and_in_a_product(prior_dtype, antipodal):
    """A float64 point under a float32 mixture (and a float32 point under a float64 one) gives
    the float64 density and Riemannian gradient, alone and as a factor of a product."""
    torch.manual_seed(0)
    other = torch.float64 if prior_dtype == torch.float32 else torch.float32
    mix = PowerSphericalMixture(_unit(5, 4, dtype=prior_dtype), 8.0, antipodal=antipodal)
    box = UniformBox(torch.zeros(3, dtype=prior_dtype), torch.ones(3, dtype=prior_dtype))
    ref = PowerSphericalMixture(mix.locs.double(), 8.0, antipodal=antipodal)
    q = _unit(20, 4, dtype=other)
    h = torch.cat([torch.rand(20, 3, dtype=other), q], -1)
    for dist, point, part in (
        (mix, q, slice(0, 4)),
        (ProductDistribution([box, mix]), h, slice(3, 7)),
    ):
        point = point.clone().requires_grad_(True)
        lp = dist.log_prob(point)
        lp.sum().backward()
        assert lp.dtype == torch.float64 and point.grad.dtype == other
        q64 = q.double().clone().requires_grad_(True)
        expected = torch.logsumexp(torch.log(ref.weights) + ref.component_log_prob(q64), -1)
        expected.sum().backward()
        tol = 1e-5  # float32 locations or points are unit vectors to float32 precision only
        torch.testing.assert_close(lp.detach(), expected.detach(), atol=tol, rtol=0)
        tangent = ref.manifold.proju(q.double(), point.grad[:, part].double() - q64.grad)
        assert float(tangent.abs().max()) < tol


def test_a_product_checks_the_factors_that_declare_a_support() -> None:
    class Flat(torch.distributions.Distribution):  # a user's factor that declares no support
        arg_constraints: dict = {}

        def __init__(self) -> None:
            super().__init__(torch.Size(), torch.Size((1,)), validate_args=False)

        def sample(self, sample_shape=()):
            return torch.zeros(*sample_shape, 1)

        def log_prob(self, value):
            return torch.zeros(value.shape[:-1])

    sphere_part = HypersphericalUniform(3)
    value = torch.tensor([[5.0, 0.0, 0.0, 1.0], [5.0, 0.0, 0.0, 2.0]])  # the second off S^2
    product = ProductDistribution([Flat(), sphere_part], validate_args=False)
    lp = product.log_prob(value)
    assert lp[0] == -sphere_part.log_surface_area() and lp[1] == -math.inf
    with pytest.raises(ValueError, match="within the support"):
        ProductDistribution([Flat(), sphere_part]).log_prob(value)


def test_support_safe_log_prob_masks_points_off_the_support() -> None:
    from torch.distributions import Uniform

    from sbi_manifold.distributions.support import support_safe_log_prob

    box = Independent(Uniform(torch.zeros(2), torch.ones(2), validate_args=True), 1)
    prior = ProductDistribution([box, HypersphericalUniform(3)], validate_args=True)
    inside = torch.tensor([0.5, 0.5, 0.0, 0.0, 1.0])
    points = torch.stack([inside, inside + torch.tensor([2.0, 0, 0, 0, 0]), inside * 2])
    points.requires_grad_(True)
    state = torch.random.get_rng_state()
    lp = support_safe_log_prob(prior)(points)  # no error although the prior validates
    assert torch.equal(torch.random.get_rng_state(), state)
    assert float(lp[0]) == pytest.approx(-HypersphericalUniform(3).log_surface_area(), abs=1e-6)
    assert lp[1] == -math.inf and lp[2] == -math.inf
    lp[0].backward()
    assert torch.isfinite(points.grad).all() and (points.grad[1:] == 0).all()
    # the same masking as a prior whose checks are off
    unchecked = ProductDistribution([box, HypersphericalUniform(3)], validate_args=False)
    torch.testing.assert_close(unchecked.log_prob(points.detach()), lp.detach())
