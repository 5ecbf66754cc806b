r"""The training loop of ratio estimators: Adam, step size cut on plateaus, early stopping.

Each step takes a batch of positives :math:`(\theta_i, x_i, c_i)`, embeds :math:`(x_i, c_i)`
once, draws :math:`K` negatives :math:`\theta'_{ik}` per positive and minimises the classifier
loss of :mod:`sbi_manifold.inference.nre` on :math:`\ell(\theta_i, x_i, c_i)` and
:math:`\ell(\theta'_{ik}, x_i, c_i)`. After every epoch the loss on a held-out validation set
decides early stopping; the weights of the best epoch are kept.

Why these defaults (measured on the toy direction and rotation tasks, 10^4 simulations):

- The validation negatives are drawn once, so that epochs compare, and there are
  :math:`K_v = \max(K, 16)` of them per validation row: the loss estimate averages the negative
  term over :math:`K_v` draws (the same expectation as with one) and so has a smaller variance.
- The jitter of the validation curve comes mostly from the weights themselves: at a constant
  step size Adam keeps moving around the optimum, and early stopping then fires while the step
  size is still large (a cosine schedule planned over ``max_epochs`` had hardly decayed when
  stopping fired at epoch ~25 of ~280). The step size is therefore halved every
  :math:`\lceil P / 4 \rceil` epochs without improvement (:math:`P` = ``stop_after_epochs``),
  down to 1% of the initial one, so that it is cut three times before the patience runs out
  and each cut lets the loss settle lower (ReduceLROnPlateau in effect, Adam's state kept).
  On the rotation task this took the NRE's C2ST from 0.593 to 0.564 (seed 0) and from 0.580
  to 0.549 (seed 1), for about twice the epochs; seed-to-seed noise is about 0.02.
- When ``max_epochs`` is given, it is a budget the run will likely use up (expensive networks
  trained for a few epochs), and the step size is also cosine-annealed over it to 1%, so that
  budgeted runs still end at a small step size (in runs capped at 20 epochs the plateau cuts
  did not fire and the result equals the plain cosine schedule).

Simulations whose contexts are shared (many grasps per scene) are stored once per context and
batched by context: an epoch visits the contexts in random order and each batch holds whole
groups of rows, so that a network embeds each context of the batch once
(:meth:`RatioEstimator.embed_grouped`); the validation split is then made by context too.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import torch
from torch import Tensor, nn

from sbi_manifold.estimator import RatioEstimator

__all__ = ["TrainConfig", "TrainingHistory", "Simulations", "Batch", "fit"]

SCHEDULES = ("auto", "plateau", "cosine", "cosine+plateau", "constant")
NegativeSampler = Callable[[Tensor, "Tensor | None", int, "Tensor | None"], Tensor]


@dataclass
class Batch:
    """Rows of a batch: ``theta (B, D)``, ``x (B, *X)``, ``contexts`` and ``context_index``.

    Without grouping ``contexts`` holds one row per simulation ``(B, *C)`` (or is ``None``) and
    ``context_index`` is ``None``; with grouping ``contexts`` holds the ``U`` distinct contexts
    and row ``b`` uses ``contexts[context_index[b]]``.
    """

    theta: Tensor
    x: Tensor
    contexts: Tensor | None
    context_index: Tensor | None

    def embed(self, estimator: RatioEstimator) -> Tensor:
        """The estimator's embedding of the rows, ``(B, E)``."""
        if self.context_index is None:
            return estimator.embed(self.x, self.contexts)
        return estimator.embed_grouped(self.x, self.contexts, self.context_index)


@dataclass
class Simulations:
    """Stored simulations: ``theta (N, D)``, ``x (N, *X)``, a context table ``(M, *C)`` (or
    ``None``) and ``context_index (N,)`` into it; ``grouped`` when contexts are shared."""

    theta: Tensor
    x: Tensor
    contexts: Tensor | None
    context_index: Tensor | None
    grouped: bool

    def __len__(self) -> int:
        return len(self.theta)

    def to(self, device: torch.device | str) -> Simulations:
        """The simulations with theta, x and the context table on ``device``; the integer
        ``context_index`` stays on the CPU with the batching's index arithmetic."""
        move = None if self.contexts is None else self.contexts.to(device)
        return Simulations(
            self.theta.to(device), self.x.to(device), move, self.context_index, self.grouped
        )

    def rows(self, idx: Tensor) -> Batch:
        """The :class:`Batch` of rows ``idx``."""
        theta, x = self.theta[idx], self.x[idx]
        if self.contexts is None:
            return Batch(theta, x, None, None)
        index = self.context_index[idx]
        if not self.grouped:
            return Batch(theta, x, self.contexts[index], None)
        unique, inverse = torch.unique(index, return_inverse=True)
        return Batch(theta, x, self.contexts[unique], inverse)

    def split(self, num_validation: int) -> tuple[Tensor, Tensor]:
        """Random ``(train_idx, val_idx)``; by context when grouped (about ``num_validation``
        validation rows, whole contexts only). Uses torch's global random state."""
        n = len(self)
        if not self.grouped:
            perm = torch.randperm(n)
            return perm[num_validation:], perm[:num_validation]
        used = torch.unique(self.context_index)
        order = used[torch.randperm(len(used))]
        counts = torch.bincount(self.context_index, minlength=len(self.contexts))[order]
        num_ctx = int(torch.searchsorted(counts.cumsum(0), torch.tensor(num_validation))) + 1
        is_val = torch.zeros(len(self.contexts), dtype=torch.bool)
        is_val[order[: min(num_ctx, len(order) - 1)]] = True
        val = is_val[self.context_index]
        return torch.nonzero(~val).squeeze(1), torch.nonzero(val).squeeze(1)

    def epoch_order(self, train_idx: Tensor) -> Tensor:
        """A random order of ``train_idx``; grouped by context (contexts in random order)."""
        if not self.grouped:
            return train_idx[torch.randperm(len(train_idx))]
        context_rank = torch.randperm(len(self.contexts)).double()
        key = context_rank[self.context_index[train_idx]] + torch.rand(len(train_idx)).double()
        return train_idx[torch.argsort(key)]


@dataclass
class TrainConfig:
    """Options of :func:`fit` (see :meth:`ManifoldNRE.train` for the shared ones).

    ``lr_schedule``: ``"auto"`` (default: ``"cosine+plateau"`` when ``max_epochs`` is given, a
    budget to anneal over, else ``"plateau"``), ``"plateau"`` (multiply the step size by
    ``lr_factor`` after every :attr:`plateau_patience` epochs without improvement),
    ``"cosine"`` (annealed per step over ``max_epochs`` epochs down to ``min_lr_ratio`` times
    ``learning_rate``), ``"cosine+plateau"`` (both factors) or ``"constant"``; the step size
    never falls below ``min_lr_ratio * learning_rate``. ``num_validation_negatives``: at least
    this many fixed negatives per validation row.
    """

    batch_size: int = 256
    learning_rate: float = 1e-3
    max_epochs: int | None = None
    stop_after_epochs: int = 10
    clip_max_norm: float | None = 5.0
    num_negatives: int = 1
    max_steps: int = 10_000
    show_progress: bool = False
    lr_schedule: str = "auto"
    lr_factor: float = 0.5
    lr_patience: int | None = None
    min_lr_ratio: float = 0.01
    num_validation_negatives: int = 16

    def __post_init__(self) -> None:
        if self.batch_size < 2:
            raise ValueError(f"batch_size must be >= 2, got {self.batch_size}.")
        if self.learning_rate <= 0:
            raise ValueError(f"learning_rate must be > 0, got {self.learning_rate}.")
        if self.max_epochs is not None and self.max_epochs < 1:
            raise ValueError(f"max_epochs must be >= 1 or None, got {self.max_epochs}.")
        if self.stop_after_epochs < 1:
            raise ValueError(f"stop_after_epochs must be >= 1, got {self.stop_after_epochs}.")
        if self.num_negatives < 1:
            raise ValueError(f"num_negatives must be >= 1, got {self.num_negatives}.")
        if self.lr_schedule not in SCHEDULES:
            raise ValueError(f"lr_schedule must be one of {SCHEDULES}, got {self.lr_schedule!r}.")
        if not 0.0 < self.lr_factor < 1.0:
            raise ValueError(f"lr_factor must be in (0, 1), got {self.lr_factor}.")
        if self.lr_patience is not None and self.lr_patience < 1:
            raise ValueError(f"lr_patience must be >= 1 or None, got {self.lr_patience}.")
        if not 0.0 < self.min_lr_ratio <= 1.0:
            raise ValueError(f"min_lr_ratio must be in (0, 1], got {self.min_lr_ratio}.")
        if self.num_validation_negatives < 1:
            raise ValueError(
                f"num_validation_negatives must be >= 1, got {self.num_validation_negatives}."
            )

    @property
    def plateau_patience(self) -> int:
        """Epochs without improvement before the step size is cut: ``lr_patience``, or by
        default a quarter of ``stop_after_epochs`` (at least 1), so that the step size is cut
        a few times before early stopping can fire."""
        if self.lr_patience is not None:
            return self.lr_patience
        return max(1, math.ceil(self.stop_after_epochs / 4))

    def schedule(self) -> tuple[bool, bool]:
        """``(anneal, cut_on_plateau)``: which factors of the step size are on."""
        name = self.lr_schedule
        if name == "auto":
            name = "plateau" if self.max_epochs is None else "cosine+plateau"
        return "cosine" in name, "plateau" in name

    def step_size(self, step: int, total_steps: int, plateau_scale: float) -> float:
        """The step size of gradient step ``step`` (0-based) of ``total_steps``: the cosine
        factor (if on) times ``plateau_scale``, at least ``min_lr_ratio * learning_rate``."""
        lr, floor = self.learning_rate, self.learning_rate * self.min_lr_ratio
        if self.schedule()[0]:
            cosine = 0.5 * (1 + math.cos(math.pi * min(step, total_steps) / total_steps))
            lr = floor + (lr - floor) * cosine
        return max(lr * plateau_scale, floor)

    def validation_negatives_for(self) -> int:
        """Negatives per validation row: ``max(num_negatives, num_validation_negatives)``."""
        return max(self.num_negatives, self.num_validation_negatives)

    def epochs_for(self, num_train: int) -> int:
        """``max_epochs``, or by default as many as ``max_steps`` allow, within [20, 500]."""
        if self.max_epochs is not None:
            return self.max_epochs
        steps_per_epoch = max(1, math.ceil(num_train / self.batch_size))
        return int(min(500, max(20, self.max_steps // steps_per_epoch)))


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
    learning_rate: list[float] = field(default_factory=list)

    def to_dict(self) -> dict:
        """Plain-type dictionary (for checkpoints)."""
        return asdict(self)


def _pair_loss(est: RatioEstimator, loss_fn: nn.Module, batch: Batch, negatives: Tensor) -> Tensor:
    emb = batch.embed(est)  # once per batch, shared by positives and negatives
    return loss_fn(
        est.log_ratio_from_embedding(batch.theta, emb),
        est.log_ratio_from_embedding(negatives, emb),
    )


def _validation_loss(
    est: RatioEstimator,
    loss_fn: nn.Module,
    sims: Simulations,
    val_idx: Tensor,
    negatives: Tensor,
    chunk: int = 4096,
) -> float:
    est.eval()
    total = 0.0
    with torch.no_grad():
        for b in range(0, len(val_idx), chunk):
            part = torch.arange(b, min(b + chunk, len(val_idx)))
            value = _pair_loss(est, loss_fn, sims.rows(val_idx[part]), negatives[:, part])
            total += float(value) * len(part)
    return total / len(val_idx)


def fit(
    estimator: RatioEstimator,
    sims: Simulations,
    train_idx: Tensor,
    val_idx: Tensor,
    validation_negatives: Tensor,
    sample_negatives: NegativeSampler,
    loss_fn: nn.Module,
    config: TrainConfig,
    history: TrainingHistory,
) -> RatioEstimator:
    """Train ``estimator`` in place and return it in eval mode with ``history`` attached.

    Args:
        estimator: the network to train.
        sims: all simulations.
        train_idx, val_idx: indices of the training and validation rows.
        validation_negatives: fixed negatives for the validation rows, ``(K, N_val, D)``.
        sample_negatives: ``(theta (B, D), contexts, K, context_index) -> (K, B, D)``.
        loss_fn: ``(log_r_joint (B,), log_r_marginal (K, B)) -> scalar``.
        config: the loop's options.
        history: an empty record to fill.

    Uses torch's global random state (the caller seeds it).
    """
    n_train = len(train_idx)
    max_epochs = config.epochs_for(n_train)
    steps_per_epoch = max(1, math.ceil(n_train / config.batch_size))
    optimizer = torch.optim.Adam(estimator.parameters(), lr=config.learning_rate)
    cut_on_plateau = config.schedule()[1]
    plateau_scale, step = 1.0, 0
    best_state = copy.deepcopy(estimator.state_dict())
    start = time.perf_counter()
    epochs = range(max_epochs)
    bar = None
    if config.show_progress:
        from tqdm.auto import tqdm

        bar = epochs = tqdm(epochs, desc="training", unit="epoch")
    for epoch in epochs:
        estimator.train()
        total, count = 0.0, 0
        order = sims.epoch_order(train_idx)
        for b in range(0, n_train, config.batch_size):
            idx = order[b : b + config.batch_size]
            if len(idx) < 2:  # shuffled negatives need two rows
                continue
            batch = sims.rows(idx)
            negatives = sample_negatives(
                batch.theta, batch.contexts, config.num_negatives, batch.context_index
            )
            value = _pair_loss(estimator, loss_fn, batch, negatives)
            lr = config.step_size(step, max_epochs * steps_per_epoch, plateau_scale)
            for group in optimizer.param_groups:
                group["lr"] = lr
            step += 1
            optimizer.zero_grad()
            value.backward()
            if config.clip_max_norm is not None:
                nn.utils.clip_grad_norm_(estimator.parameters(), config.clip_max_norm)
            optimizer.step()
            total += float(value.detach()) * len(idx)
            count += len(idx)
        history.train_loss.append(total / max(count, 1))
        history.validation_loss.append(
            _validation_loss(estimator, loss_fn, sims, val_idx, validation_negatives)
        )
        history.epochs = epoch + 1
        history.learning_rate.append(optimizer.param_groups[0]["lr"])
        if history.validation_loss[-1] < history.best_validation_loss:
            history.best_validation_loss = history.validation_loss[-1]
            history.best_epoch = epoch
            best_state = copy.deepcopy(estimator.state_dict())
        elif cut_on_plateau and (epoch - history.best_epoch) % config.plateau_patience == 0:
            plateau_scale *= config.lr_factor
        if bar is not None:
            bar.set_postfix(train=history.train_loss[-1], val=history.validation_loss[-1])
        if epoch - history.best_epoch >= config.stop_after_epochs:
            history.stopped_early = True
            break
    if bar is not None:
        bar.close()
    estimator.load_state_dict(best_state)
    history.seconds = time.perf_counter() - start
    estimator.history = history
    return estimator.eval()
