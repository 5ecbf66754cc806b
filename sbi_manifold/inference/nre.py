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
import warnings
from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor
from torch.distributions import Distribution

from sbi_manifold.distributions.support import check_prior_on_manifold
from sbi_manifold.estimator import RatioEstimator
from sbi_manifold.inference.ensemble import EnsembleRatioEstimator
from sbi_manifold.inference.losses import BNRELoss, ContrastiveNRELoss, NRELoss
from sbi_manifold.inference.negatives import draw_negatives
from sbi_manifold.inference.posterior import ManifoldPosterior
from sbi_manifold.inference.simulation_store import SimulationStore
from sbi_manifold.inference.training import Simulations, TrainConfig, TrainingHistory, fit
from sbi_manifold.manifolds import Manifold
from sbi_manifold.nn import RatioNetwork
from sbi_manifold.simulator import Simulator, simulate_joint

__all__ = ["NRELoss", "BNRELoss", "ManifoldNRE", "NRE_B_NEGATIVES", "check_prior_on_manifold"]

Prior = Distribution | Callable[[Tensor], Distribution]

#: Negatives per positive of the default loss, NRE-B (``ManifoldNRE.train``).
NRE_B_NEGATIVES = 15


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
            and event shape ``(D,)``; or a simulator (:class:`sbi_manifold.simulator.Simulator`),
            whose prior, manifold and embedding are then used, and whose draws
            :meth:`simulate` appends.
        manifold: the parameter manifold (``manifold.D == D``); a simulator's by default.
        estimator: ``None`` (a :class:`~sbi_manifold.nn.RatioNetwork` fitted on the data), a
            dict of keyword arguments for :meth:`RatioNetwork.from_data` (e.g.
            ``{"embedding_net": net, "hidden_features": 256}``), a builder
            ``(theta, x, context) -> RatioEstimator`` called with the training rows (``context``:
            one per row, or the distinct training contexts with ``context_index``), or a
            :class:`RatioEstimator` instance (ensemble members are copies with freshly
            initialised weights).
        device: where training runs and the trained estimator lives (``"cpu"``, ``"cuda"``,
            ...; sbi's convention); simulations are stored on the CPU and moved once per
            ``train`` call. Default: the CPU.

    Raises:
        ValueError: at construction, when the prior's event size is not the manifold's or its
            draws are not on the manifold (for a conditional prior: at the first
            ``append_simulations``, with its contexts).

    Example::

        trainer = ManifoldNRE(prior, Sphere(2))
        estimator = trainer.append_simulations(theta, x).train()
        posterior = trainer.build_posterior()

        trainer = ManifoldNRE(DirectionTask())  # a simulator: simulate, append, train
        estimator = trainer.simulate(5000, seed=0).train()
    """

    def __init__(
        self,
        prior: Prior | Simulator,
        manifold: Manifold | None = None,
        estimator: Any = None,
        device: torch.device | str | None = None,
    ) -> None:
        self.simulator: Simulator | None = None
        if isinstance(prior, Simulator):
            self.simulator = prior
            manifold = prior.manifold if manifold is None else manifold
            embedding = getattr(prior, "embedding_net", None)
            if estimator is None and embedding is not None:
                estimator = {"embedding_net": embedding}
            prior = prior.prior
        if manifold is None:
            raise ValueError("manifold is required unless a simulator is given")
        self.conditional = _is_conditional(prior)
        if not isinstance(manifold, Manifold):
            raise ValueError(f"manifold must be a Manifold, got {type(manifold).__name__}.")
        if not self.conditional:
            check_prior_on_manifold(prior, manifold)
        self._prior_checked = not self.conditional
        self.prior = prior
        self.manifold = manifold
        self.estimator = estimator
        self.device = torch.device("cpu" if device is None else device)
        self._store = SimulationStore(manifold, self.conditional)
        self.num_excluded = 0
        self.trained_estimator: RatioEstimator | None = None

    # ------------------------------------------------------------------ data
    def simulate(self, num_simulations: int, seed: int = 0, per_context: int = 1) -> ManifoldNRE:
        r"""Draw ``num_simulations`` simulations of the joint from the simulator given at
        construction and append them (:func:`sbi_manifold.simulator.simulate_joint`: with
        contexts, ``per_context`` parameters per drawn context, stored once per context).

        Returns:
            ``self``, so calls chain: ``ManifoldNRE(task).simulate(5000).train()``.

        Raises:
            ValueError: the trainer was built from a prior, not a simulator.
        """
        if self.simulator is None:
            raise ValueError(
                "simulate needs a simulator: build ManifoldNRE(simulator), or pass your own "
                "draws to append_simulations(theta, x)"
            )
        theta, x, context, index = simulate_joint(
            self.simulator, num_simulations, seed=seed, per_context=per_context
        )
        return self.append_simulations(theta, x, context, index)

    def append_simulations(
        self,
        theta: Tensor,
        x: Tensor,
        context: Tensor | None = None,
        context_index: Tensor | None = None,
    ) -> ManifoldNRE:
        """Store simulations; rows with a NaN or inf in theta, x or their context are dropped.

        Args:
            theta: parameters ``(N, D)`` on the manifold.
            x: observations ``(N, *x_shape)``.
            context: contexts ``(N, *context_shape)``, one per row; or, with ``context_index``,
                a table ``(M, *context_shape)`` of distinct contexts (e.g. one per scene).
                Required with a conditional prior.
            context_index: integers ``(N,)`` in ``[0, M)``: row ``i`` has context
                ``context[context_index[i]]``. Each context is then stored once, training
                batches are grouped by context and the validation split is made by context.

        Returns:
            ``self``, so calls chain. The number of dropped rows is added to
            ``self.num_excluded`` and reported with a warning.
        """
        chunk = self._store.prepare(theta, x, context, context_index)
        if chunk.dropped:
            warnings.warn(
                f"append_simulations: excluded {chunk.dropped} of {chunk.offered} simulations "
                "with NaN or inf values.",
                stacklevel=2,
            )
            self.num_excluded += chunk.dropped
        if not self._prior_checked:  # a conditional prior, checked with the first contexts
            check_prior_on_manifold(self.prior(chunk.first_contexts(8)), self.manifold)
            self._prior_checked = True
        self._store.add(chunk)
        return self

    def stored(self) -> Simulations:
        """The stored simulations, contexts kept as a table (see :class:`Simulations`)."""
        return self._store.stored()

    def simulations(self) -> tuple[Tensor, Tensor, Tensor | None]:
        """All stored simulations ``(theta (N, D), x (N, *X), context (N, *C) or None)``,
        contexts repeated per row."""
        sims = self.stored()
        context = None if sims.contexts is None else sims.contexts[sims.context_index]
        return sims.theta, sims.x, context

    # ------------------------------------------------------------- negatives
    def sample_negatives(
        self,
        theta: Tensor,
        context: Tensor | None = None,
        num_negatives: int = 1,
        context_index: Tensor | None = None,
    ) -> Tensor:
        r"""Contrastive parameters :math:`\theta'` ``(K, B, D)`` for a batch ``theta (B, D)``,
        drawn from this trainer's prior (:func:`~sbi_manifold.inference.negatives.
        draw_negatives`: other rows of the batch, or fresh draws of a conditional prior at
        each row's context). Uses torch's global random state.
        """
        return draw_negatives(
            self.prior, self.conditional, theta, context, num_negatives, context_index
        )

    # -------------------------------------------------------------- training
    def train(
        self,
        loss: str = "nre_b",
        ensemble: int = 1,
        batch_size: int = 256,
        learning_rate: float = 1e-3,
        max_epochs: int | None = None,
        validation_fraction: float = 0.1,
        stop_after_epochs: int = 10,
        clip_max_norm: float | None = 5.0,
        seed: int = 0,
        show_progress: bool = False,
        num_negatives: int | None = None,
        max_steps: int = 10_000,
        lmbda: float = 100.0,
    ) -> RatioEstimator:
        """Train an estimator (or an ensemble) on the stored simulations.

        Args:
            loss: ``"nre_b"`` (the default: contrastive,
                :class:`~sbi_manifold.inference.losses.ContrastiveNRELoss`, calibrated
                posteriors at the accuracy of NRE, ``benchmarks/default_loss.py``), ``"nre"``
                (binary cross-entropy: the paper's protocol, one negative per positive) or
                ``"bnre"`` (balanced, conservative). NRE-B's log ratio is exact up to a constant
                per observation: posteriors, MAPs and coverage are unaffected, a log ratio
                compared across observations is not.
            ensemble: number of members; ``> 1`` returns an :class:`EnsembleRatioEstimator`
                whose member ``i`` is trained with seed ``seed + i`` (its own split too). Its
                members' ratios are averaged, except with ``"nre_b"``, whose members are exact
                only up to a constant per observation: their log ratios are averaged
                (``combine="log_ratio"``; on the rotation task four such members cut the KL
                divergence to the exact posterior by a third against a single one).
            batch_size: positives per gradient step.
            learning_rate: Adam's initial step size; it is halved after every
                ``ceil(stop_after_epochs / 4)`` epochs without improvement of the validation
                loss and, when ``max_epochs`` is given, also cosine-annealed over those epochs;
                never below 1% of it.
            max_epochs: epochs at most; default: as many as ``max_steps`` gradient steps
                allow, within [20, 500].
            validation_fraction: share of the data held out for early stopping (its loss
                is estimated with ``max(num_negatives, 16)`` fixed negatives per row).
            stop_after_epochs: stop when the validation loss has not improved for this many
                epochs; the best epoch's weights are kept.
            clip_max_norm: gradient norm clipping (``None`` turns it off).
            seed: seed of the split, initialisation, batching and negatives; torch's global
                random state is left as it was.
            show_progress: a tqdm bar over epochs.
            num_negatives: negatives per positive (``K``; sbi's ``num_atoms`` is ``K + 1``);
                default :data:`NRE_B_NEGATIVES` for ``"nre_b"``, 1 for the others.
            max_steps: the gradient-step budget behind the default ``max_epochs``.
            lmbda: BNRE's balance weight.

        Returns:
            The trained estimator (eval mode), with ``estimator.history`` a
            :class:`TrainingHistory` (for an ensemble, the list of the members').
        """
        if loss not in ("nre", "bnre", "nre_b"):
            raise ValueError(f"loss must be 'nre', 'bnre' or 'nre_b', got {loss!r}.")
        if num_negatives is None:
            num_negatives = NRE_B_NEGATIVES if loss == "nre_b" else 1
        if ensemble < 1:
            raise ValueError(f"ensemble must be >= 1, got {ensemble}.")
        if not 0.0 < validation_fraction < 1.0:
            raise ValueError(f"validation_fraction must be in (0, 1), got {validation_fraction}.")
        config = TrainConfig(
            batch_size=batch_size,
            learning_rate=learning_rate,
            max_epochs=max_epochs,
            stop_after_epochs=stop_after_epochs,
            clip_max_norm=clip_max_norm,
            num_negatives=num_negatives,
            max_steps=max_steps,
            show_progress=show_progress,
        )
        losses = {"nre": NRELoss, "bnre": lambda: BNRELoss(lmbda), "nre_b": ContrastiveNRELoss}
        loss_fn = losses[loss]()
        cpu_sims = self.stored()
        sims = cpu_sims.to(self.device)
        n_val = max(1, int(round(validation_fraction * len(sims))))
        members = []
        for i in range(ensemble):
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(seed + i)
                train_idx, val_idx = sims.split(n_val)
                if len(train_idx) < 2 or len(val_idx) < 1:
                    raise ValueError(
                        f"too few simulations ({len(sims)}) or contexts to split off a "
                        "validation set."
                    )
                val_negatives = self._validation_negatives(sims, train_idx, val_idx, config)
                history = TrainingHistory(loss, seed + i, len(train_idx), len(val_idx))
                estimator = self._build_estimator(cpu_sims, train_idx).to(self.device)
                members.append(
                    fit(estimator, sims, train_idx, val_idx, val_negatives,
                        self.sample_negatives, loss_fn, config, history)
                )  # fmt: skip
        if ensemble == 1:
            self.trained_estimator = members[0]
        else:
            combine = "log_ratio" if loss == "nre_b" else "ratio"
            self.trained_estimator = EnsembleRatioEstimator(members, combine=combine).eval()
            self.trained_estimator.history = [m.history for m in members]
        return self.trained_estimator

    def _validation_negatives(
        self, sims: Simulations, train_idx: Tensor, val_idx: Tensor, config: TrainConfig
    ) -> Tensor:
        """``(K_v, N_val, D)`` negatives drawn once, so that validation losses of different
        epochs compare; ``K_v = max(K, 16)`` to lower the estimate's variance."""
        k = config.validation_negatives_for()
        if self.conditional:
            val = sims.rows(val_idx)
            return self.sample_negatives(val.theta, val.contexts, k, val.context_index)
        return sims.theta[train_idx[torch.randint(len(train_idx), (k, len(val_idx)))]]

    def _build_estimator(self, sims: Simulations, train_idx: Tensor) -> RatioEstimator:
        """A fresh estimator; the default network fits its standardisations on the training
        rows (and on the distinct training contexts)."""
        train = sims.rows(train_idx)
        theta, x, context = train.theta, train.x, train.contexts

        spec = self.estimator
        if spec is None or isinstance(spec, dict):
            return RatioNetwork.from_data(self.manifold, theta, x, context, **(spec or {}))
        if isinstance(spec, RatioEstimator):
            est = copy.deepcopy(spec)
            for module in est.modules():
                if module is not est and hasattr(module, "reset_parameters"):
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

    # ------------------------------------------------------------- posterior
    def build_posterior(self, estimator: RatioEstimator | None = None) -> ManifoldPosterior:
        """``ManifoldPosterior(estimator, prior, manifold)``; default: the last trained one."""
        estimator = estimator if estimator is not None else self.trained_estimator
        if estimator is None:
            raise ValueError("no estimator: call train() first or pass estimator=.")
        return ManifoldPosterior(estimator, self.prior, self.manifold, device=self.device)
