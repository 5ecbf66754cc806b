r"""Amortised neural ratio estimation (NRE) for parameters on manifolds.

A classifier :math:`d_\phi(\theta, x, c) = \sigma(\ell_\phi(\theta, x, c))` is trained to tell
*positive* tuples from the joint, :math:`(\theta, x, c) \sim p(\theta \mid c)\, p(x \mid \theta,
c)\, p(c)`, from *negative* tuples from the product of marginals, :math:`(\theta', x, c) \sim
p(\theta' \mid c)\, p(x \mid c)\, p(c)`. The Bayes-optimal classifier is

.. math::

    d^*(\theta, x, c) = \frac{p(x, \theta \mid c)}{p(x, \theta \mid c) + p(x \mid c)\,
    p(\theta \mid c)}, \qquad
    \ell^* = \log \frac{d^*}{1 - d^*} = \log r(\theta, x \mid c) = \log \frac{p(x \mid \theta,
    c)}{p(x \mid c)},

so the logit is the log ratio and :math:`\log p(\theta \mid x, c) = \ell^* + \log p(\theta
\mid c)` (Hermans et al. 2020, "Likelihood-free MCMC with amortized approximate ratio
estimators").

Losses (both classes weighted equally, :math:`K` negatives per positive averaged):

- ``"nre"`` (:class:`NRELoss`): binary cross-entropy
  :math:`-\tfrac12 \mathbb{E}_{\text{joint}}[\log \sigma(\ell)] - \tfrac12
  \mathbb{E}_{\text{marg}}[\log \sigma(-\ell)]`.
- ``"bnre"`` (:class:`BNRELoss`, Delaunoy et al. 2022, "Towards reliable simulation-based
  inference with balanced neural ratio estimation"): the same plus the balance term
  :math:`\lambda\, (\mathbb{E}_{\text{joint}}[d] + \mathbb{E}_{\text{marg}}[d] - 1)^2`,
  :math:`\lambda = 100`, which pushes the estimator towards conservative posteriors.

Negatives :math:`\theta'` for a positive :math:`(\theta_i, x_i, c_i)`:

- unconditional prior :math:`p(\theta)`: :math:`\theta' = \theta_j` for a random :math:`j \ne i`
  of the same batch (shuffling across the batch, as sbi and lampe do); :math:`\theta_j` is a
  draw of :math:`p(\theta)` independent of :math:`x_i`.
- conditional prior :math:`p(\theta \mid c)` (a callable ``context -> Distribution``): a fresh
  draw :math:`\theta' \sim p(\theta \mid c_i)`. Shuffling would draw :math:`\theta'` from the
  marginal :math:`\int p(\theta \mid c) p(c) dc` instead, and the classifier would learn
  :math:`p(x \mid \theta, c) p(\theta \mid c) / (p(x \mid c) p(\theta))`, wrong by the factor
  :math:`p(\theta \mid c) / p(\theta)`.
"""

from __future__ import annotations

import copy
import math
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.distributions import Distribution

from sbi_manifold.inference.ensemble import EnsembleRatioEstimator
from sbi_manifold.inference.estimator import RatioEstimator

if TYPE_CHECKING:
    from sbi_manifold.inference.posterior import ManifoldPosterior
    from sbi_manifold.manifolds import Manifold

__all__ = ["NRELoss", "BNRELoss", "TrainingHistory", "ManifoldNRE"]

Prior = Distribution | Callable[[Tensor], Distribution]


class NRELoss(nn.Module):
    r"""Binary cross-entropy of the ratio classifier.

    ``forward(log_r_joint, log_r_marginal)`` with ``log_r_joint`` of shape ``(B,)`` (positives)
    and ``log_r_marginal`` of shape ``(K, B)`` or ``(B,)`` (negatives) returns
    :math:`-\tfrac12 \overline{\log \sigma(\ell_+)} - \tfrac12 \overline{\log \sigma(-\ell_-)}`.
    """

    def forward(self, log_r_joint: Tensor, log_r_marginal: Tensor) -> Tensor:
        return -0.5 * (F.logsigmoid(log_r_joint).mean() + F.logsigmoid(-log_r_marginal).mean())


class BNRELoss(NRELoss):
    r"""Balanced NRE loss: :class:`NRELoss` plus
    :math:`\lambda (\overline{\sigma(\ell_+)} + \overline{\sigma(\ell_-)} - 1)^2`.

    Args:
        lmbda: weight :math:`\lambda` of the balance term (100 in Delaunoy et al. 2022).
    """

    def __init__(self, lmbda: float = 100.0) -> None:
        super().__init__()
        self.lmbda = float(lmbda)

    def forward(self, log_r_joint: Tensor, log_r_marginal: Tensor) -> Tensor:
        balance = torch.sigmoid(log_r_joint).mean() + torch.sigmoid(log_r_marginal).mean() - 1
        return super().forward(log_r_joint, log_r_marginal) + self.lmbda * balance.square()


@dataclass
class TrainingHistory:
    """Training record kept on a trained estimator as ``estimator.history``.

    Attributes:
        train_loss, validation_loss: mean loss per epoch.
        best_epoch: epoch (0-based) whose weights were kept (lowest validation loss).
        epochs: epochs run; seconds: wall time; stopped_early: early stopping fired.
        num_train, num_validation: sizes of the two splits; seed and loss: as passed.
    """

    loss: str
    seed: int
    num_train: int
    num_validation: int
    train_loss: list[float] = field(default_factory=list)
    validation_loss: list[float] = field(default_factory=list)
    best_epoch: int = -1
    best_validation_loss: float = math.inf
    epochs: int = 0
    seconds: float = 0.0
    stopped_early: bool = False

    def to_dict(self) -> dict:
        """Plain-type dictionary (for checkpoints)."""
        return asdict(self)


def _is_conditional(prior: Any) -> bool:
    if isinstance(prior, Distribution):
        return False
    if callable(prior):
        return True
    raise ValueError(
        "prior must be a torch Distribution or a callable context -> Distribution, "
        f"got {type(prior).__name__}."
    )


class ManifoldNRE:
    r"""Train ratio estimators :math:`\log r(\theta, x \mid c)` for :math:`\theta` on a manifold.

    Args:
        prior: a ``Distribution`` over points of shape ``(D,)``, or a conditional prior: a
            callable mapping contexts ``(B, *C)`` to a ``Distribution`` with batch shape ``(B,)``
            and event shape ``(D,)``.
        manifold: the parameter manifold (``manifold.D == D``).
        estimator: ``None`` (a :class:`~sbi_manifold.nn.RatioNetwork` fitted on the data), a
            dict of keyword arguments for :meth:`RatioNetwork.from_data` (e.g.
            ``{"embedding_net": net, "hidden_features": 256}``), a builder
            ``(theta, x, context) -> RatioEstimator``, or a :class:`RatioEstimator` instance
            (ensemble members are copies with freshly initialised weights).

    Example::

        trainer = ManifoldNRE(prior, Sphere(2))
        estimator = trainer.append_simulations(theta, x).train()
        posterior = trainer.build_posterior()
    """

    def __init__(self, prior: Prior, manifold: Manifold, estimator: Any = None) -> None:
        self.conditional = _is_conditional(prior)
        self.prior = prior
        self.manifold = manifold
        self.estimator = estimator
        self._theta: list[Tensor] = []
        self._x: list[Tensor] = []
        self._context: list[Tensor] = []
        self.num_excluded = 0
        self.trained_estimator: RatioEstimator | None = None

    # ------------------------------------------------------------------ data
    def append_simulations(
        self, theta: Tensor, x: Tensor, context: Tensor | None = None
    ) -> ManifoldNRE:
        """Store simulations; rows with a NaN or inf in theta, x or context are dropped.

        Args:
            theta: parameters ``(N, D)`` on the manifold.
            x: observations ``(N, *x_shape)``.
            context: contexts ``(N, *context_shape)``; required with a conditional prior.

        Returns:
            ``self``, so calls chain. The number of dropped rows is added to
            ``self.num_excluded`` and reported with a warning.
        """
        theta, x = torch.as_tensor(theta), torch.as_tensor(x)
        context = None if context is None else torch.as_tensor(context)
        self._check_shapes(theta, x, context)
        valid = _finite_rows(theta) & _finite_rows(x)
        if context is not None:
            valid &= _finite_rows(context)
        dropped = int((~valid).sum())
        if dropped:
            warnings.warn(
                f"append_simulations: excluded {dropped} of {len(valid)} simulations with "
                "NaN or inf values.",
                stacklevel=2,
            )
            self.num_excluded += dropped
            theta, x = theta[valid], x[valid]
            context = None if context is None else context[valid]
        if len(theta) == 0:
            raise ValueError("append_simulations: no valid simulations left.")
        self.manifold.check(theta, "theta")
        self._theta.append(theta.float())
        self._x.append(x.float())
        if context is not None:
            self._context.append(context.float())
        return self

    def _check_shapes(self, theta: Tensor, x: Tensor, context: Tensor | None) -> None:
        d = int(self.manifold.D)
        if theta.dim() != 2 or theta.shape[1] != d:
            raise ValueError(f"theta must have shape (N, {d}), got {tuple(theta.shape)}.")
        n = theta.shape[0]
        if x.dim() < 2 or x.shape[0] != n:
            raise ValueError(
                f"x must have shape (N, *x_shape) with N = {n} rows like theta, "
                f"got {tuple(x.shape)}."
            )
        if self.conditional and context is None:
            raise ValueError("context is required: the prior is conditional, p(theta | context).")
        if context is not None and (context.dim() < 2 or context.shape[0] != n):
            raise ValueError(
                f"context must have shape (N, *context_shape) with N = {n}, "
                f"got {tuple(context.shape)}."
            )
        if self._x and tuple(x.shape[1:]) != tuple(self._x[0].shape[1:]):
            raise ValueError(
                f"x has event shape {tuple(x.shape[1:])} but earlier simulations had "
                f"{tuple(self._x[0].shape[1:])}."
            )
        if self._theta and (context is None) != (not self._context):
            raise ValueError("context must be given for all simulations or for none.")
        if self._context and tuple(context.shape[1:]) != tuple(self._context[0].shape[1:]):
            raise ValueError(
                f"context has event shape {tuple(context.shape[1:])} but earlier simulations "
                f"had {tuple(self._context[0].shape[1:])}."
            )

    def simulations(self) -> tuple[Tensor, Tensor, Tensor | None]:
        """All stored simulations ``(theta (N, D), x (N, *X), context (N, *C) or None)``."""
        if not self._theta:
            raise ValueError("no simulations: call append_simulations(theta, x) first.")
        context = torch.cat(self._context) if self._context else None
        return torch.cat(self._theta), torch.cat(self._x), context

    # ------------------------------------------------------------- negatives
    def sample_negatives(
        self, theta: Tensor, context: Tensor | None = None, num_negatives: int = 1
    ) -> Tensor:
        r"""Draw contrastive parameters :math:`\theta'` for each row of a batch.

        Args:
            theta: the batch's parameters ``(B, D)``.
            context: the batch's contexts ``(B, *C)`` (required with a conditional prior).
            num_negatives: ``K``, the number of negatives per positive.

        Returns:
            ``(K, B, D)``: with an unconditional prior ``theta[j]`` for random ``j != i``;
            with a conditional prior fresh draws from ``prior(context)`` (row ``i`` from
            :math:`p(\theta \mid c_i)`). Uses torch's global random state.
        """
        b = theta.shape[0]
        if self.conditional:
            if context is None:
                raise ValueError("context is required to sample from a conditional prior.")
            dist = self.prior(context)
            with torch.no_grad():
                draws = dist.sample((num_negatives,))
            if tuple(draws.shape) != (num_negatives, b, theta.shape[-1]):
                raise ValueError(
                    f"prior(context) must have batch_shape ({b},) and event_shape "
                    f"({theta.shape[-1]},); its samples have shape {tuple(draws.shape[1:])}."
                )
            return draws.to(theta.dtype)
        if b < 2:
            raise ValueError("shuffling negatives needs a batch of at least 2 simulations.")
        offsets = torch.randint(1, b, (num_negatives, b))
        return theta[(torch.arange(b) + offsets) % b]

    # -------------------------------------------------------------- training
    def train(
        self,
        loss: str = "nre",
        ensemble: int = 1,
        batch_size: int = 256,
        learning_rate: float = 1e-3,
        max_epochs: int | None = None,
        validation_fraction: float = 0.1,
        stop_after_epochs: int = 10,
        clip_max_norm: float | None = 5.0,
        seed: int = 0,
        show_progress: bool = False,
        num_negatives: int = 1,
        max_steps: int = 10_000,
        lmbda: float = 100.0,
    ) -> RatioEstimator:
        """Train an estimator (or an ensemble) on the stored simulations.

        Args:
            loss: ``"nre"`` or ``"bnre"``.
            ensemble: number of members; ``> 1`` returns an :class:`EnsembleRatioEstimator`
                whose member ``i`` is trained with seed ``seed + i``.
            batch_size: positives per gradient step.
            learning_rate: Adam's step size (decayed by cosine annealing over the run).
            max_epochs: epochs at most; default: as many as ``max_steps`` steps allow
                (at least 20, at most 500).
            validation_fraction: share of the data held out for early stopping.
            stop_after_epochs: stop when the validation loss has not improved for this many
                epochs; the best weights are kept.
            clip_max_norm: gradient norm clipping (``None`` turns it off).
            seed: seed of the split, initialisation, batching and negatives.
            show_progress: a tqdm bar over epochs.
            num_negatives: negatives per positive (``K``).
            max_steps: the default budget of gradient steps (see ``max_epochs``).
            lmbda: BNRE's balance weight.

        Returns:
            The trained estimator, with ``estimator.history`` a :class:`TrainingHistory` (a list
            of them for an ensemble).
        """
        if loss not in ("nre", "bnre"):
            raise ValueError(f"loss must be 'nre' or 'bnre', got {loss!r}.")
        if ensemble < 1:
            raise ValueError(f"ensemble must be >= 1, got {ensemble}.")
        if not 0.0 < validation_fraction < 1.0:
            raise ValueError(f"validation_fraction must be in (0, 1), got {validation_fraction}.")
        if batch_size < 2 or num_negatives < 1:
            raise ValueError("batch_size must be >= 2 and num_negatives >= 1.")
        loss_fn = NRELoss() if loss == "nre" else BNRELoss(lmbda)
        theta, x, context = self.simulations()
        n_val = max(1, int(round(validation_fraction * len(theta))))
        if len(theta) - n_val < 2:
            raise ValueError(f"too few simulations ({len(theta)}) to split off a validation set.")
        members = []
        for i in range(ensemble):
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(seed + i)
                members.append(
                    self._train_one(
                        theta, x, context, n_val, loss_fn, loss, batch_size, learning_rate,
                        max_epochs, stop_after_epochs, clip_max_norm, seed + i, show_progress,
                        num_negatives, max_steps,
                    )
                )  # fmt: skip
        if ensemble == 1:
            self.trained_estimator = members[0]
        else:
            self.trained_estimator = EnsembleRatioEstimator(members)
            self.trained_estimator.history = [m.history for m in members]
        return self.trained_estimator

    def _build_estimator(self, theta: Tensor, x: Tensor, context: Tensor | None) -> RatioEstimator:
        from sbi_manifold.nn import RatioNetwork

        spec = self.estimator
        if spec is None or isinstance(spec, dict):
            return RatioNetwork.from_data(self.manifold, theta, x, context, **(spec or {}))
        if isinstance(spec, RatioEstimator):
            est = copy.deepcopy(spec)
            for module in est.modules():
                if hasattr(module, "reset_parameters"):
                    module.reset_parameters()
            return est
        if callable(spec):
            est = spec(theta, x, context)
            if not isinstance(est, RatioEstimator):
                raise ValueError(
                    f"the estimator builder returned a {type(est).__name__}, not a RatioEstimator."
                )
            return est
        raise ValueError(
            "estimator must be None, a dict of RatioNetwork options, a builder callable or a "
            f"RatioEstimator, got {type(spec).__name__}."
        )

    def _train_one(
        self, theta, x, context, n_val, loss_fn, loss_name, batch_size, learning_rate,
        max_epochs, stop_after_epochs, clip_max_norm, seed, show_progress, num_negatives,
        max_steps,
    ) -> RatioEstimator:  # fmt: skip
        perm = torch.randperm(len(theta))
        val_idx, train_idx = perm[:n_val], perm[n_val:]
        n_train = len(train_idx)
        est = self._build_estimator(
            theta[train_idx], x[train_idx], None if context is None else context[train_idx]
        )
        steps_per_epoch = max(1, math.ceil(n_train / batch_size))
        if max_epochs is None:
            max_epochs = int(min(500, max(20, max_steps // steps_per_epoch)))
        optimizer = torch.optim.Adam(est.parameters(), lr=learning_rate)
        scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(
            optimizer, T_max=max_epochs * steps_per_epoch, eta_min=learning_rate * 0.01
        )
        val = _take(theta, x, context, val_idx)
        val_neg = self._validation_negatives(theta[train_idx], val[2], n_val, num_negatives)
        history = TrainingHistory(loss_name, seed, n_train, n_val)
        best_state = copy.deepcopy(est.state_dict())
        start = time.perf_counter()
        epochs = range(max_epochs)
        bar = None
        if show_progress:
            from tqdm.auto import tqdm

            bar = epochs = tqdm(epochs, desc="training", unit="epoch")
        for epoch in epochs:
            est.train()
            total, count = 0.0, 0
            order = train_idx[torch.randperm(n_train)]
            for b in range(0, n_train, batch_size):
                idx = order[b : b + batch_size]
                if len(idx) < 2:
                    continue
                th, xx, cc = _take(theta, x, context, idx)
                value = self._batch_loss(est, loss_fn, th, xx, cc, num_negatives)
                optimizer.zero_grad()
                value.backward()
                if clip_max_norm is not None:
                    nn.utils.clip_grad_norm_(est.parameters(), clip_max_norm)
                optimizer.step()
                scheduler.step()
                total += float(value.detach()) * len(idx)
                count += len(idx)
            history.train_loss.append(total / max(count, 1))
            history.validation_loss.append(self._validation_loss(est, loss_fn, val, val_neg))
            history.epochs = epoch + 1
            if history.validation_loss[-1] < history.best_validation_loss:
                history.best_validation_loss = history.validation_loss[-1]
                history.best_epoch = epoch
                best_state = copy.deepcopy(est.state_dict())
            if bar is not None:
                bar.set_postfix(train=history.train_loss[-1], val=history.validation_loss[-1])
            if epoch - history.best_epoch >= stop_after_epochs:
                history.stopped_early = True
                break
        if bar is not None:
            bar.close()
        est.load_state_dict(best_state)
        est.eval()
        history.seconds = time.perf_counter() - start
        est.history = history
        return est

    def _validation_negatives(
        self, theta_train: Tensor, context_val: Tensor | None, n_val: int, k: int
    ) -> Tensor:
        """Negatives drawn once, so that validation losses of different epochs compare."""
        if self.conditional:
            return self.sample_negatives(theta_train[:n_val], context_val, k)
        return theta_train[torch.randint(len(theta_train), (k, n_val))]

    def _batch_loss(self, est, loss_fn, theta, x, context, num_negatives) -> Tensor:
        emb = est.embed(x, context)  # once per batch, shared by positives and negatives
        negatives = self.sample_negatives(theta, context, num_negatives)
        return loss_fn(
            est.log_ratio_from_embedding(theta, emb), est.log_ratio_from_embedding(negatives, emb)
        )

    def _validation_loss(self, est, loss_fn, val, val_neg) -> float:
        est.eval()
        theta, x, context = val
        total = 0.0
        with torch.no_grad():
            for b in range(0, len(theta), 4096):
                sl = slice(b, b + 4096)
                emb = est.embed(x[sl], None if context is None else context[sl])
                pos = est.log_ratio_from_embedding(theta[sl], emb)
                neg = est.log_ratio_from_embedding(val_neg[:, sl], emb)
                total += float(loss_fn(pos, neg)) * len(pos)
        return total / len(theta)

    # ------------------------------------------------------------- posterior
    def build_posterior(self, estimator: RatioEstimator | None = None) -> ManifoldPosterior:
        """``ManifoldPosterior(estimator, prior, manifold)``; default: the last trained one."""
        from sbi_manifold.inference.posterior import ManifoldPosterior

        estimator = estimator if estimator is not None else self.trained_estimator
        if estimator is None:
            raise ValueError("no estimator: call train() first or pass estimator=.")
        return ManifoldPosterior(estimator, self.prior, self.manifold)


def _finite_rows(value: Tensor) -> Tensor:
    """``(N, ...) -> (N,)`` bool: every entry of the row is finite."""
    return torch.isfinite(value.reshape(value.shape[0], -1)).all(dim=1)


def _take(theta: Tensor, x: Tensor, context: Tensor | None, idx: Tensor):
    return theta[idx], x[idx], None if context is None else context[idx]
