"""ManifoldNRE: the trained ratio recovers known posteriors; negatives; input checks; features."""

import math

import pytest
import torch

from sbi_manifold.distributions import HypersphericalUniform, PowerSpherical
from sbi_manifold.inference import EnsembleRatioEstimator, ManifoldNRE, RatioEstimator
from sbi_manifold.inference.losses import ContrastiveNRELoss
from sbi_manifold.inference.nre import BNRELoss, NRELoss
from sbi_manifold.inference.training import TrainConfig, TrainingHistory, fit
from sbi_manifold.manifolds import Euclidean, Product, Quaternion, Sphere
from sbi_manifold.nn import (
    ParameterFeatures,
    RatioNetwork,
    quaternion_outer_features,
    quaternion_rotation_features,
)

KAPPA = 10.0


def fibonacci_sphere(n: int) -> torch.Tensor:
    """n nearly uniform points on S^2, shape (n, 3)."""
    i = torch.arange(n) + 0.5
    polar = torch.acos(1 - 2 * i / n)
    azimuth = math.pi * (1 + 5**0.5) * i
    return torch.stack(
        [torch.cos(azimuth) * torch.sin(polar), torch.sin(azimuth) * torch.sin(polar),
         torch.cos(polar)], dim=-1,
    )  # fmt: skip


def direction_task(n: int, seed: int = 0):
    """theta ~ U(S^2), x ~ PS(theta, KAPPA): the posterior is PS(theta; x, KAPPA)."""
    torch.manual_seed(seed)
    theta = HypersphericalUniform(3).sample((n,))
    x = PowerSpherical(theta, torch.full((n,), KAPPA)).sample()
    return theta, x


def grid_posteriors(log_weights: torch.Tensor, grid: torch.Tensor):
    """Normalised grid posteriors (G, B) and their mean vectors (B, 3)."""
    w = torch.softmax(log_weights, dim=0)
    return w, (w[..., None] * grid[:, None]).sum(0)


@pytest.fixture(scope="module")
def direction_estimator():
    torch.set_num_threads(1)  # module fixtures run before conftest's per-test setting
    theta, x = direction_task(3000)
    trainer = ManifoldNRE(HypersphericalUniform(3), Sphere(2))
    estimator = trainer.append_simulations(theta, x).train(seed=0)
    return trainer, estimator


def test_direction_posterior_matches_exact(direction_estimator):
    # log r + log prior must equal KAPPA log(1 + theta.x) up to a constant in theta.
    _, est = direction_estimator
    grid = fibonacci_sphere(4000)
    torch.manual_seed(1)
    xo = HypersphericalUniform(3).sample((20,))
    with torch.no_grad():
        log_r = est.log_ratio_from_embedding(grid[:, None], est.embed(xo))  # (G, 20)
    exact = KAPPA * torch.log1p((grid[:, None] * xo).sum(-1))
    w, mean = grid_posteriors(log_r, grid)
    w_exact, mean_exact = grid_posteriors(exact, grid)
    angle = torch.rad2deg(torch.acos(torch.cosine_similarity(mean, xo, dim=-1).clamp(-1, 1)))
    assert angle.mean() < 8.0 and angle.max() < 15.0  # measured 4.1 and 6.6 degrees
    assert (mean.norm(dim=-1) - mean_exact.norm(dim=-1)).abs().mean() < 0.03
    total_variation = 0.5 * (w - w_exact).abs().sum(0)
    assert total_variation.mean() < 0.15  # measured 0.08
    corr = [
        torch.corrcoef(torch.stack([log_r[m, j], exact[m, j]]))[0, 1]
        for j, m in enumerate((w_exact > 1e-4).T)
    ]
    assert torch.stack(corr).min() > 0.9  # measured min 0.94, mean 0.97


def test_contrastive_loss_recovers_the_exact_posterior():
    # NRE-B learns log r up to a constant per observation: the grid posteriors must match.
    theta, x = direction_task(2000)
    trainer = ManifoldNRE(HypersphericalUniform(3), Sphere(2), {"hidden_features": 64})
    est = trainer.append_simulations(theta, x).train(
        loss="nre_b", num_negatives=8, max_epochs=30, seed=0
    )
    grid = fibonacci_sphere(4000)
    torch.manual_seed(1)
    xo = HypersphericalUniform(3).sample((20,))
    with torch.no_grad():
        log_r = est.log_ratio_from_embedding(grid[:, None], est.embed(xo))
    w, mean = grid_posteriors(log_r, grid)
    w_exact, mean_exact = grid_posteriors(KAPPA * torch.log1p((grid[:, None] * xo).sum(-1)), grid)
    angle = torch.rad2deg(torch.acos(torch.cosine_similarity(mean, xo, dim=-1).clamp(-1, 1)))
    assert angle.mean() < 8.0
    assert (mean.norm(dim=-1) - mean_exact.norm(dim=-1)).abs().mean() < 0.05  # the spread
    assert (0.5 * (w - w_exact).abs().sum(0)).mean() < 0.2


def test_history_and_early_stopping(direction_estimator):
    trainer, est = direction_estimator
    h = est.history
    assert isinstance(h, TrainingHistory)
    assert len(h.train_loss) == len(h.validation_loss) == h.epochs > 0
    assert h.validation_loss[h.best_epoch] == h.best_validation_loss == min(h.validation_loss)
    assert h.num_train + h.num_validation == 3000
    assert h.validation_loss[h.best_epoch] < math.log(2)  # better than chance
    assert trainer.trained_estimator is est and not est.training


def test_step_size_is_cut_on_plateaus_and_early_stopping_keeps_the_best(direction_estimator):
    # Default schedule: the step size halves every ceil(stop_after_epochs / 4) = 3 epochs
    # without improvement, never below 1% of learning_rate; it never rises.
    _, est = direction_estimator
    h = est.history
    lr = torch.tensor(h.learning_rate)
    assert len(lr) == h.epochs and lr[0] == 1e-3
    assert (lr.diff() <= 0).all() and lr.min() >= 1e-5
    # This run stops early (34 of at most 500 epochs): the last stop_after_epochs epochs did
    # not improve, and the step size was cut 3 times in them.
    assert h.stopped_early and h.epochs < TrainConfig().epochs_for(h.num_train)
    assert h.epochs - 1 - h.best_epoch == 10
    assert lr[-1] <= lr[h.best_epoch] / 8 + 1e-12


def test_train_config_schedule_options():
    assert TrainConfig().plateau_patience == 3
    assert TrainConfig(stop_after_epochs=20).plateau_patience == 5
    assert TrainConfig(stop_after_epochs=1).plateau_patience == 1
    assert TrainConfig(lr_patience=7).plateau_patience == 7
    assert TrainConfig().validation_negatives_for() == 16
    assert TrainConfig(num_negatives=32).validation_negatives_for() == 32
    for bad in (
        dict(lr_schedule="step"),
        dict(lr_factor=1.0),
        dict(lr_patience=0),
        dict(min_lr_ratio=0.0),
        dict(num_validation_negatives=0),
    ):
        with pytest.raises(ValueError, match=next(iter(bad))):
            TrainConfig(**bad)


def test_step_size_schedules():
    total = 50
    cosine = TrainConfig(max_epochs=5, lr_schedule="cosine")
    opt = torch.optim.Adam([torch.zeros(1, requires_grad=True)], lr=1e-3)
    ref = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=total, eta_min=1e-5)
    for step in range(total):
        assert math.isclose(cosine.step_size(step, total, 1.0), opt.param_groups[0]["lr"])
        opt.step()
        ref.step()
    assert TrainConfig().schedule() == (False, True)  # no budget: plateau cuts only
    assert TrainConfig(max_epochs=5).schedule() == (True, True)  # a budget: anneal over it too
    assert TrainConfig(lr_schedule="constant").step_size(7, total, 1.0) == 1e-3
    assert TrainConfig().step_size(0, total, 1e-6) == 1e-5  # the floor, 1% of learning_rate


def test_cosine_schedule_is_still_available():
    theta, x = direction_task(400)
    trainer = ManifoldNRE(HypersphericalUniform(3), Sphere(2)).append_simulations(theta, x)
    sims = trainer.stored()
    torch.manual_seed(0)
    train_idx, val_idx = sims.split(40)
    config = TrainConfig(max_epochs=3, lr_schedule="cosine")
    negatives = trainer._validation_negatives(sims, train_idx, val_idx, config)
    assert negatives.shape == (16, 40, 3)
    est = fit(
        trainer._build_estimator(sims, train_idx),
        sims,
        train_idx,
        val_idx,
        negatives,
        trainer.sample_negatives,
        NRELoss(),
        config,
        TrainingHistory("nre", 0, 360, 40),
    )
    lr = est.history.learning_rate  # annealed per step over 3 epochs x 2 steps
    assert len(lr) == 3 and 1e-3 > lr[0] > lr[1] > lr[2] >= 1e-5


def test_estimator_is_differentiable_and_embedding_split_agrees(direction_estimator):
    _, est = direction_estimator
    theta = HypersphericalUniform(3).sample((50,)).requires_grad_(True)
    x = HypersphericalUniform(3).sample((50,))
    out = est(theta, x)
    assert out.shape == (50,)
    (grad,) = torch.autograd.grad(out.sum(), theta)
    assert torch.isfinite(grad).all() and grad.abs().sum() > 0
    emb = est.embed(x[:1])
    many = est.log_ratio_from_embedding(theta, emb)
    torch.testing.assert_close(many, est(theta, x[:1].expand(50, 3)))


def test_bnre_is_balanced():
    theta, x = direction_task(2000)
    trainer = ManifoldNRE(HypersphericalUniform(3), Sphere(2)).append_simulations(theta, x)
    est = trainer.train(loss="bnre", max_epochs=15, seed=1)
    assert est.history.loss == "bnre"
    theta_v, x_v = direction_task(2000, seed=5)
    with torch.no_grad():
        d_joint = torch.sigmoid(est(theta_v, x_v)).mean()
        d_marg = torch.sigmoid(est(theta_v.roll(1, 0), x_v)).mean()
    assert abs(float(d_joint + d_marg) - 1.0) < 0.05


def test_losses_by_hand():
    pos, neg = torch.tensor([2.0, -1.0]), torch.tensor([[0.5, -3.0]])
    expected = -0.5 * (torch.log(torch.sigmoid(pos)).mean() + torch.log(torch.sigmoid(-neg)).mean())
    torch.testing.assert_close(NRELoss()(pos, neg), expected)
    balance = torch.sigmoid(pos).mean() + torch.sigmoid(neg).mean() - 1
    torch.testing.assert_close(BNRELoss(100.0)(pos, neg), expected + 100 * balance**2)
    # Contrastive: -mean log softmax of the positive among K + 1, minus log(K + 1).
    negs = torch.tensor([[0.5, -3.0], [1.0, 0.0]])
    logits = torch.stack([pos, *negs])
    contrastive = -torch.log_softmax(logits, 0)[0].mean() - math.log(3)
    torch.testing.assert_close(ContrastiveNRELoss()(pos, negs), contrastive)
    assert float(ContrastiveNRELoss()(torch.zeros(4), torch.zeros(5, 4))) == pytest.approx(0.0)
    # A constant per observation cancels: the loss learns log r up to c(x).
    shift = torch.tensor([3.0, -7.0])
    torch.testing.assert_close(ContrastiveNRELoss()(pos + shift, negs + shift), contrastive)


def conditional_prior(kappa: float = 50.0):
    return lambda c: PowerSpherical(c, torch.full(c.shape[:1], kappa))


def test_conditional_negatives_come_from_p_theta_given_c():
    kappa = 50.0
    trainer = ManifoldNRE(conditional_prior(kappa), Sphere(2))
    context = HypersphericalUniform(3).sample((8,))
    theta = HypersphericalUniform(3).sample((8,))
    negatives = trainer.sample_negatives(theta, context, num_negatives=2000)
    assert negatives.shape == (2000, 8, 3)
    cos = (negatives * context).sum(-1)  # t = c_i . theta' ~ law of PS(c_i, kappa)
    alpha, beta = 1.0 + kappa, 1.0  # E[t] = (alpha - beta) / (alpha + beta) for d = 3
    torch.testing.assert_close(cos.mean(0), torch.full((8,), (alpha - beta) / (alpha + beta)),
                               atol=0.01, rtol=0)  # fmt: skip
    # rows really follow their own context: the other contexts are far away on average
    assert (negatives * context.roll(1, 0)).sum(-1).mean() < 0.9


def test_unconditional_negatives_are_other_rows():
    trainer = ManifoldNRE(HypersphericalUniform(3), Sphere(2))
    theta = HypersphericalUniform(3).sample((16,))
    negatives = trainer.sample_negatives(theta, num_negatives=5)
    assert negatives.shape == (5, 16, 3)
    match = (negatives[:, :, None] == theta[None, None]).all(-1)  # (5, 16, 16)
    assert (match.sum(-1) == 1).all()  # every negative is a row of the batch
    assert not match.diagonal(dim1=1, dim2=2).any()  # ... never the positive's own row


def test_conditional_prior_training_beats_shuffling():
    # c ~ U(S^2), theta ~ PS(c, 5), x ~ PS(theta, 10): p(theta | x, c) oc (1+t.x)^10 (1+t.c)^5.
    n, kc = 3000, 5.0
    torch.manual_seed(0)
    c = HypersphericalUniform(3).sample((n,))
    theta = conditional_prior(kc)(c).sample()
    x = PowerSpherical(theta, torch.full((n,), KAPPA)).sample()
    grid = fibonacci_sphere(3000)
    torch.manual_seed(3)
    co = HypersphericalUniform(3).sample((20,))
    xo = PowerSpherical(conditional_prior(kc)(co).sample(), torch.full((20,), KAPPA)).sample()
    log_prior = kc * torch.log1p((grid[:, None] * co).sum(-1))
    exact = KAPPA * torch.log1p((grid[:, None] * xo).sum(-1)) + log_prior
    w_exact, _ = grid_posteriors(exact, grid)
    tv = {}
    priors = {"conditional": conditional_prior(kc), "shuffled": HypersphericalUniform(3)}
    for name, prior in priors.items():
        est = ManifoldNRE(prior, Sphere(2)).append_simulations(theta, x, c).train(max_epochs=20)
        with torch.no_grad():
            log_post = est.log_ratio_from_embedding(grid[:, None], est.embed(xo, co)) + log_prior
        tv[name] = float((0.5 * (grid_posteriors(log_post, grid)[0] - w_exact).abs().sum(0)).mean())
    assert tv["conditional"] < 0.12  # measured 0.07
    assert tv["shuffled"] > tv["conditional"] + 0.05  # measured 0.20: shuffling is biased here


def test_ensemble_training_returns_ensemble():
    theta, x = direction_task(600)
    trainer = ManifoldNRE(HypersphericalUniform(3), Sphere(2)).append_simulations(theta, x)
    est = trainer.train(ensemble=2, max_epochs=2)
    assert isinstance(est, EnsembleRatioEstimator) and len(est) == 2
    assert [h.seed for h in est.history] == [0, 1]
    a, b = est.estimators
    assert not torch.equal(a(theta[:5], x[:5]), b(theta[:5], x[:5]))


class ShiftedRatio(RatioEstimator):
    """A member ``log r(theta, x) + c(x)``: what NRE-B learns, with its own constant per x."""

    def __init__(self, base: RatioEstimator, shift: float) -> None:
        super().__init__(base.manifold, base.x_shape, embedding_dim=base.embedding_dim)
        self.base, self.shift = base, shift

    def embed(self, x, context=None):
        return self.base.embed(x, context)

    def log_ratio_from_embedding(self, theta, embedding):
        c = self.shift * embedding.sum(-1)  # a function of x alone
        return self.base.log_ratio_from_embedding(theta, embedding) + c


def test_mean_log_ratio_ensemble_ignores_each_members_constant():
    manifold = Sphere(2)
    torch.manual_seed(0)
    nets = [RatioNetwork(manifold, (3,), hidden_features=16) for _ in range(2)]
    theta, x = direction_task(8)
    grid = fibonacci_sphere(50)
    for combine, invariant in (("log_ratio", True), ("ratio", False)):
        plain = EnsembleRatioEstimator(nets, combine=combine)
        shifted = EnsembleRatioEstimator(
            [ShiftedRatio(nets[0], 0.0), ShiftedRatio(nets[1], 30.0)], combine=combine
        )
        with torch.no_grad():  # (G, B) log posteriors on a grid, normalised over the grid
            a = torch.log_softmax(plain(grid[:, None], x), 0)
            b = torch.log_softmax(shifted(grid[:, None], x), 0)
        assert torch.allclose(a, b, atol=1e-4) == invariant, combine
    with torch.no_grad():
        mean = torch.stack([n(theta, x) for n in nets]).mean(0)
        out = EnsembleRatioEstimator(nets, combine="log_ratio")(theta, x)
    torch.testing.assert_close(out, mean)
    with pytest.raises(ValueError, match="combine"):
        EnsembleRatioEstimator(nets, combine="mean")


def test_the_default_loss_is_nre_b_with_15_negatives():
    import inspect

    from sbi_manifold.inference.nre import NRE_B_NEGATIVES

    theta, x = direction_task(300)
    trainer = ManifoldNRE(HypersphericalUniform(3), Sphere(2)).append_simulations(theta, x)
    assert inspect.signature(trainer.train).parameters["loss"].default == "nre_b"
    assert trainer.train(max_epochs=1).history.loss == "nre_b" and NRE_B_NEGATIVES == 15


def test_contrastive_ensemble_averages_log_ratios_and_keeps_it_in_checkpoints(tmp_path):
    from sbi_manifold.inference import load_estimator, save_estimator

    theta, x = direction_task(600)
    trainer = ManifoldNRE(HypersphericalUniform(3), Sphere(2)).append_simulations(theta, x)
    est = trainer.train(loss="nre_b", num_negatives=3, ensemble=2, max_epochs=2)
    assert est.combine == "log_ratio"
    assert trainer.train(ensemble=2, max_epochs=1).combine == "log_ratio"  # NRE-B, the default
    assert trainer.train(loss="nre", ensemble=2, max_epochs=1).combine == "ratio"
    save_estimator(est, tmp_path / "ens.pt")
    loaded = load_estimator(tmp_path / "ens.pt")
    assert loaded.combine == "log_ratio"
    with torch.no_grad():
        torch.testing.assert_close(loaded(theta[:5], x[:5]), est(theta[:5], x[:5]))


def test_training_is_reproducible():
    theta, x = direction_task(400)
    outs = []
    for show_progress in (False, True):
        trainer = ManifoldNRE(HypersphericalUniform(3), Sphere(2)).append_simulations(theta, x)
        state = torch.get_rng_state()
        est = trainer.train(max_epochs=2, seed=7, show_progress=show_progress)
        assert torch.equal(torch.get_rng_state(), state)  # the global generator is untouched
        outs.append(est(theta[:10], x[:10]).detach())
    torch.testing.assert_close(outs[0], outs[1], rtol=0, atol=0)


def test_nan_rows_are_excluded_with_count():
    theta, x = direction_task(100)
    x[3, 0] = float("nan")
    x[10, 2] = float("inf")
    trainer = ManifoldNRE(HypersphericalUniform(3), Sphere(2))
    with pytest.warns(UserWarning, match="excluded 2 of 100"):
        trainer.append_simulations(theta, x)
    assert trainer.num_excluded == 2
    assert trainer.simulations()[0].shape == (98, 3)
    theta[0] = float("nan")
    with pytest.warns(UserWarning, match="excluded 1 of 100"):
        trainer.append_simulations(theta, torch.zeros(100, 3) + x.nan_to_num())
    assert trainer.num_excluded == 3


def test_bad_inputs_raise_clear_errors():
    theta, x = direction_task(20)
    trainer = ManifoldNRE(HypersphericalUniform(3), Sphere(2))
    with pytest.raises(ValueError, match="theta"):
        trainer.append_simulations(theta * 2.0, x)  # off the sphere
    with pytest.raises(ValueError, match=r"theta must have shape \(N, 3\)"):
        trainer.append_simulations(theta[:, :2], x)
    with pytest.raises(ValueError, match="x must have shape"):
        trainer.append_simulations(theta, x[:10])
    with pytest.raises(ValueError, match="no simulations"):
        trainer.train()
    trainer.append_simulations(theta, x)
    with pytest.raises(ValueError, match="event shape"):
        trainer.append_simulations(theta, torch.zeros(20, 4))
    with pytest.raises(ValueError, match="loss must be"):
        trainer.train(loss="npe")
    with pytest.raises(ValueError, match="validation_fraction"):
        trainer.train(validation_fraction=1.5)
    for bad, match in [({"batch_size": 1}, "batch_size"), ({"num_negatives": 0}, "num_negatives"),
                       ({"max_epochs": 0}, "max_epochs"), ({"ensemble": 0}, "ensemble"),
                       ({"learning_rate": -1.0}, "learning_rate")]:  # fmt: skip
        with pytest.raises(ValueError, match=match):
            trainer.train(**bad)
    conditional = ManifoldNRE(conditional_prior(), Sphere(2))
    with pytest.raises(ValueError, match="context is required"):
        conditional.append_simulations(theta, x)
    with pytest.raises(ValueError, match="prior must be"):
        ManifoldNRE("uniform", Sphere(2))
    with pytest.raises(ValueError, match="no valid simulations left: all 2 rows hold a NaN"):
        ManifoldNRE(HypersphericalUniform(3), Sphere(2)).append_simulations(
            theta[:2] * float("nan"), x[:2]
        )


def test_append_simulations_chains_and_accepts_user_estimators():
    theta, x = direction_task(200)
    template = RatioNetwork(Sphere(2), (3,), hidden_features=16, num_blocks=1)
    trainer = ManifoldNRE(HypersphericalUniform(3), Sphere(2), estimator=template)
    assert trainer.append_simulations(theta, x) is trainer
    est = trainer.train(max_epochs=1)
    assert isinstance(est, RatioEstimator) and est is not template
    options = ManifoldNRE(HypersphericalUniform(3), Sphere(2), estimator={"hidden_features": 8})
    est = options.append_simulations(theta, x).train(max_epochs=1)
    assert est.head.inp.out_features == 8


def test_quaternion_features_are_sign_invariant_and_injective_up_to_sign():
    manifold = Product(Euclidean(3), Quaternion())
    theta = manifold.random(64)
    flipped = torch.cat([theta[:, :3], -theta[:, 3:]], dim=-1)
    net = RatioNetwork.from_data(manifold, theta, torch.randn(64, 2))
    x = torch.randn(64, 2)
    torch.testing.assert_close(net(theta, x), net(flipped, x))
    q = theta[:, 3:]
    outer = quaternion_outer_features(q)
    assert outer.shape == (64, 10) and outer.abs().max() <= 1 + 1e-6
    # q q^T determines q up to sign: its leading eigenvector is +-q
    diag = (outer[:, :4] + 1) / 2
    assert torch.allclose(diag.sum(-1), torch.ones(64), atol=1e-5)
    rot = quaternion_rotation_features(q).reshape(64, 3, 3)
    eye = torch.eye(3).expand(64, 3, 3)
    torch.testing.assert_close(rot @ rot.transpose(1, 2), eye, atol=1e-5, rtol=0)
    torch.testing.assert_close(torch.linalg.det(rot), torch.ones(64), atol=1e-5, rtol=0)


def test_euclidean_features_zscore_and_box():
    manifold = Product(Euclidean(2), Sphere(2))
    theta = torch.cat([torch.randn(500, 2) * 3 + 1, Sphere(2).random(500)], dim=-1)
    z = ParameterFeatures(manifold, theta)(theta)
    torch.testing.assert_close(z[:, :2].mean(0), torch.zeros(2), atol=1e-5, rtol=0)
    torch.testing.assert_close(z[:, :2].std(0), torch.ones(2), atol=1e-5, rtol=0)
    torch.testing.assert_close(z[:, 2:], theta[:, 2:])
    bounds = (torch.tensor([0.0, -2.0]), torch.tensor([1.0, 2.0]))
    box = ParameterFeatures(manifold, euclidean="box", bounds=bounds)
    corners = torch.tensor([[0.0, -2.0, 0, 0, 1], [1.0, 2.0, 0, 0, 1]])
    torch.testing.assert_close(box(corners)[:, :2], torch.tensor([[-1.0, -1.0], [1.0, 1.0]]))
    with pytest.raises(ValueError, match="bounds"):
        ParameterFeatures(manifold, euclidean="box")


def test_context_embedding_is_computed_once_per_group():
    # x (G, K, *X) with context (G, 1, *C): the context net sees G inputs, not G * K.
    calls = []

    class CountingNet(torch.nn.Module):
        def forward(self, c):
            calls.append(c.shape[0])
            return c.flatten(1)

    manifold = Product(Euclidean(3), Quaternion())
    net = RatioNetwork(manifold, (1,), (2, 2), context_embedding_net=CountingNet())
    calls.clear()
    emb = net.embed(torch.randn(4, 32, 1), torch.randn(4, 1, 2, 2))
    assert calls == [4] and emb.shape == (4, 32, net.embedding_dim)
    out = net.log_ratio_from_embedding(manifold.random(4, 32), emb)
    assert out.shape == (4, 32)
    with pytest.raises(ValueError, match="context"):
        net.embed(torch.randn(4, 1))


def test_build_posterior_combines_ratio_and_prior(direction_estimator):
    trainer, est = direction_estimator
    posterior = trainer.build_posterior()
    assert posterior.estimator is est
    torch.manual_seed(4)
    theta, xo = HypersphericalUniform(3).sample((30,)), HypersphericalUniform(3).sample()
    with torch.no_grad():
        expected = est(theta, xo.expand(30, 3)) + trainer.prior.log_prob(theta)
    torch.testing.assert_close(posterior.log_prob(theta, xo), expected, rtol=1e-5, atol=1e-5)
    # the exact posterior PS(theta; x, KAPPA) has its mode at x
    mode = posterior.map(xo, num_init_samples=200, num_to_optimize=10, num_iter=100, seed=0)
    assert torch.rad2deg(torch.acos(torch.dot(mode, xo).clamp(-1, 1))) < 12.0
    with pytest.raises(ValueError, match="no estimator"):
        ManifoldNRE(HypersphericalUniform(3), Sphere(2)).build_posterior()


def grouped_task(num_contexts: int, per_context: int, kc: float = 5.0, seed: int = 0):
    """Rows sharing contexts: c_m ~ U(S^2), theta ~ PS(c_m, kc), x ~ PS(theta, KAPPA)."""
    torch.manual_seed(seed)
    contexts = HypersphericalUniform(3).sample((num_contexts,))
    index = torch.arange(num_contexts).repeat_interleave(per_context)
    theta = conditional_prior(kc)(contexts[index]).sample()
    x = PowerSpherical(theta, torch.full((len(theta),), KAPPA)).sample()
    return theta, x, contexts, index


def test_grouped_negatives_follow_each_rows_context():
    trainer = ManifoldNRE(conditional_prior(50.0), Sphere(2))
    contexts = HypersphericalUniform(3).sample((3,))
    index = torch.tensor([2, 0, 2, 2, 1, 0])
    negatives = trainer.sample_negatives(torch.zeros(6, 3), contexts, 500, index)
    assert negatives.shape == (500, 6, 3)
    cos = (negatives * contexts[index]).sum(-1).mean(0)
    torch.testing.assert_close(cos, torch.full((6,), 50.0 / 52.0), atol=0.01, rtol=0)
    assert not torch.equal(negatives[:, 0], negatives[:, 2])  # same context, independent draws


def test_grouped_training_embeds_each_context_once_and_splits_by_context():
    calls = []

    class CountingNet(torch.nn.Module):
        def forward(self, c):
            if self.training:  # training batches only, not validation
                calls.append(c.shape[0])
            return c

    theta, x, contexts, index = grouped_task(200, 15)
    options = {"context_embedding_net": CountingNet()}
    trainer = ManifoldNRE(conditional_prior(5.0), Sphere(2), options)
    trainer.append_simulations(theta, x, contexts, context_index=index)
    assert trainer.stored().contexts.shape == (200, 3)  # stored once per context
    est = trainer.train(max_epochs=1, batch_size=150)
    # a batch of 150 rows holds 10 or 11 groups of 15 (rows of a context are contiguous)
    assert calls and max(calls) <= 11
    assert est.history.num_train + est.history.num_validation == 3000
    assert est.history.num_validation % 15 == 0  # whole contexts only
    sims = trainer.stored()
    train_idx, val_idx = sims.split(300)
    assert not set(index[train_idx].tolist()) & set(index[val_idx].tolist())


def test_grouped_training_recovers_the_posterior():
    theta, x, contexts, index = grouped_task(300, 10)
    trainer = ManifoldNRE(conditional_prior(5.0), Sphere(2))
    est = trainer.append_simulations(theta, x, contexts, context_index=index).train(max_epochs=20)
    grid = fibonacci_sphere(3000)
    _, xo, co, _ = grouped_task(20, 1, seed=9)
    log_prior = 5.0 * torch.log1p((grid[:, None] * co).sum(-1))
    exact = KAPPA * torch.log1p((grid[:, None] * xo).sum(-1)) + log_prior
    with torch.no_grad():
        log_post = est.log_ratio_from_embedding(grid[:, None], est.embed(xo, co)) + log_prior
    tv = 0.5 * (grid_posteriors(log_post, grid)[0] - grid_posteriors(exact, grid)[0]).abs().sum(0)
    assert tv.mean() < 0.12


def test_context_index_checks_and_nan_contexts():
    theta, x, contexts, index = grouped_task(5, 4)
    trainer = ManifoldNRE(conditional_prior(5.0), Sphere(2))
    with pytest.raises(ValueError, match="context_index must lie in"):
        trainer.append_simulations(theta, x, contexts, context_index=index + 1)
    with pytest.raises(ValueError, match="integer tensor of shape"):
        trainer.append_simulations(theta, x, contexts, context_index=index.float())
    contexts[1] = float("nan")
    with pytest.warns(UserWarning, match="excluded 4 of 20"):
        trainer.append_simulations(theta, x, contexts, context_index=index)
    trainer.append_simulations(theta, x, contexts.nan_to_num(1.0) / contexts.nan_to_num(1.0).norm(
        dim=-1, keepdim=True), context_index=index)  # fmt: skip
    sims = trainer.stored()
    assert len(sims) == 36 and sims.contexts.shape == (10, 3)
    assert int(sims.context_index.max()) == 9  # the second table is offset by the first


def test_a_refused_chunk_leaves_the_stored_simulations_as_they_were():
    theta, x, contexts, index = grouped_task(5, 4)
    # a conditional prior of the wrong size, found at the first contexts: nothing is stored
    wrong = ManifoldNRE(lambda c: HypersphericalUniform(4).expand(c.shape[:1]), Sphere(2))
    with pytest.raises(ValueError, match="prior and manifold do not match"):
        wrong.append_simulations(theta, x, contexts, context_index=index)
    with pytest.raises(ValueError, match="no simulations"):
        wrong.stored()
    trainer = ManifoldNRE(conditional_prior(5.0), Sphere(2))
    trainer.append_simulations(theta, x, contexts, context_index=index)
    before = trainer.stored()
    with pytest.raises(ValueError, match="theta"):  # the second chunk is off the sphere
        trainer.append_simulations(2.0 * theta, x, contexts, context_index=index)
    after = trainer.stored()
    assert len(after) == len(before) == 20
    assert torch.equal(after.theta, before.theta) and torch.equal(after.contexts, before.contexts)
    assert trainer.num_excluded == 0


def test_embed_grouped_equals_embed_of_gathered_contexts():
    manifold = Product(Euclidean(3), Quaternion())
    net = RatioNetwork(manifold, (4,), (2, 3), hidden_features=16)
    x, contexts = torch.randn(9, 4), torch.randn(3, 2, 3)
    index = torch.tensor([0, 2, 2, 1, 0, 0, 1, 2, 2])
    torch.testing.assert_close(net.embed_grouped(x, contexts, index), net.embed(x, contexts[index]))
    ensemble = EnsembleRatioEstimator([net, RatioNetwork(manifold, (4,), (2, 3))])
    torch.testing.assert_close(
        ensemble.embed_grouped(x, contexts, index), ensemble.embed(x, contexts[index])
    )


def test_weighted_negatives_are_the_exact_mean_over_a_listed_marginal():
    """K = 2 weighted negatives give the loss of listing every draw of a discrete marginal."""
    g = torch.Generator().manual_seed(0)
    pos = torch.randn(5, generator=g)
    values = torch.randn(2, 5, generator=g)  # the logits at the two values of the marginal
    counts = torch.tensor([[3, 0, 1, 2, 4], [1, 4, 3, 2, 0]])  # draws of each value, 4 each
    listed = torch.stack([
        torch.cat([values[0, b].repeat(int(counts[0, b])), values[1, b].repeat(int(counts[1, b]))])
        for b in range(5)
    ], dim=1)  # fmt: skip
    weights = counts.float() / 4
    for loss in (NRELoss(), BNRELoss(100.0)):
        torch.testing.assert_close(loss(pos, values, weights), loss(pos, listed))
    with pytest.raises(ValueError, match="sum to 1"):
        NRELoss()(pos, values, weights * 2)
    with pytest.raises(ValueError, match="negatives' shape"):
        NRELoss()(pos, values, weights[:, :4])
    with pytest.raises(ValueError, match=">= 0"):
        NRELoss()(pos, values, torch.stack([weights[0] + 1, weights[1] - 1]))
