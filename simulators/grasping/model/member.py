r"""One member of the grasp ensemble: its training loop (:func:`train_member`), with early
stopping on the validation loss or AUC and a checkpoint after every epoch.

The protocol (positives against same-scene negatives, quarter turns, hand views read once,
resuming to the weights of an uninterrupted run) is described in
:mod:`simulators.grasping.model.training`, which trains the members of an ensemble with it
and records the run.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import torch
from torch import Tensor, nn

from sbi_manifold.inference import BNRELoss, NRELoss
from simulators.grasping.model.batches import SceneTensors, scene_negatives
from simulators.grasping.model.network import GraspNetworkConfig, GraspRatioNetwork
from simulators.grasping.model.options import TrainOptions
from simulators.grasping.model.ranking import scene_scores, within_scene_auc
from simulators.grasping.model.steps import (
    batch_loss,
    prefetched_batches,
    validation_loss,
    with_views,
)

__all__ = ["split_scenes", "train_member"]


def split_scenes(num_scenes: int, fraction: float, seed: int) -> tuple[Tensor, Tensor]:
    """Random ``(train, validation)`` scene indices, each sorted: ``round(fraction *
    num_scenes)`` validation scenes (at least one, and at least one left to train on), drawn by
    ``seed``, so that member ``i`` of every run on the same scenes holds out the same ones."""
    if num_scenes < 2:
        raise ValueError(f"training needs at least 2 scenes (one for validation), got {num_scenes}")
    order = torch.randperm(num_scenes, generator=torch.Generator().manual_seed(seed))
    n_val = min(num_scenes - 1, max(1, round(fraction * num_scenes)))
    return order[n_val:].sort().values, order[:n_val].sort().values


def _save_checkpoint(path: Path, state: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def _cpu_state(module: nn.Module) -> dict:
    return {k: v.detach().cpu().clone() for k, v in module.state_dict().items()}


def train_member(
    scenes: SceneTensors,
    options: TrainOptions,
    config: GraspNetworkConfig,
    seed: int,
    folder: str | os.PathLike | None = None,
    device: str | torch.device = "cpu",
    epoch_budget: int | None = None,
    show_progress: bool = False,
) -> tuple[GraspRatioNetwork, dict]:
    """Train one member (seed ``seed``) on ``scenes``; resumable through ``folder``.

    Every epoch: the training scenes in a random order, each turned by a random quarter turn
    (``options.rotate``), in batches of ``options.scenes_per_batch`` scenes; one Adam step per
    batch with fresh negatives (the outcome of another trial of the same scene, see
    :mod:`~simulators.grasping.model.training`); then the validation loss on the held-out
    scenes with negatives drawn once, and their within-scene AUC
    (:mod:`~simulators.grasping.model.ranking`). The step size follows a cosine from
    ``learning_rate`` to 1% of it over ``options.epochs`` epochs (per step). Early stopping on
    ``options.stop_on`` (the lowest loss or the highest AUC) keeps the best epoch's weights.

    Args:
        scenes: the data (:meth:`SceneTensors.from_dataset`).
        folder: where ``checkpoint.pt`` is written after every epoch and read on start.
        device: where the network runs; the data stay on the CPU and go over per batch.
        epoch_budget: run at most this many epochs in this call, then return (the checkpoint
            lets a later call continue); None: until done.

    Returns:
        ``(network on the CPU, eval mode, best weights; history dict)``; the history has
        ``train_loss``, ``validation_loss``, ``validation_auc`` per epoch, ``best_epoch``, the
        best epoch's ``best_validation_loss`` and ``best_validation_auc``, ``epochs``,
        ``seconds`` (and per epoch), ``done``, ``num_train``, ``num_validation`` (scenes).

    Raises:
        ValueError: ``options.stop_on`` is ``"auc"`` and no validation scene has both outcomes.
    """
    device = torch.device(device)
    loss_fn = NRELoss() if options.loss == "nre" else BNRELoss()
    train_idx, val_idx = split_scenes(len(scenes), options.validation_fraction, seed)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed + 7919)
        val_success = scenes.success[val_idx, :, None]
        val_negatives = scene_negatives(val_success, k=min(4, val_success.shape[1] - 1))
        torch.manual_seed(seed)
        net = GraspRatioNetwork(config).to(device)
        rng_state = torch.get_rng_state()
    scenes = with_views(scenes, net, options, device)  # each grasp's hand view, read once
    val = scenes.take(val_idx)
    successes = val.success.sum(1)
    if options.stop_on == "auc" and not bool(
        ((successes > 0) & (successes < val.success.shape[1])).any()
    ):
        raise ValueError(
            "stop_on='auc' needs validation scenes with both outcomes; none of the "
            f"{len(val_idx)} has a success and a failure"
        )
    optimizer = torch.optim.Adam(
        net.parameters(), lr=options.learning_rate, weight_decay=options.weight_decay
    )
    steps_per_epoch = math.ceil(len(train_idx) / options.scenes_per_batch)
    total = options.epochs * steps_per_epoch
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda s: 0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * min(s, total) / total))
    )
    history = {
        "seed": seed, "num_train": len(train_idx), "num_validation": len(val_idx),
        "train_loss": [], "validation_loss": [], "validation_auc": [], "best_epoch": -1,
        "best_validation_loss": math.inf, "best_validation_auc": math.nan, "epochs": 0,
        "seconds": 0.0, "epoch_seconds": [], "done": False,
    }  # fmt: skip
    best_state = _cpu_state(net)
    checkpoint = None if folder is None else Path(folder) / "checkpoint.pt"
    if checkpoint is not None and checkpoint.is_file():
        state = torch.load(checkpoint, map_location="cpu", weights_only=True)
        net.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        rng_state, history, best_state = state["rng"], state["history"], state["best_model"]
        history.setdefault("validation_auc", [math.nan] * history["epochs"])  # older checkpoints
        history.setdefault("best_validation_auc", math.nan)
    bar = None
    if show_progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=options.epochs, initial=history["epochs"], desc=f"member seed {seed}",
                   unit="epoch")  # fmt: skip
    ran = 0
    with torch.random.fork_rng(devices=[]):
        torch.set_rng_state(rng_state)
        while not history["done"] and (epoch_budget is None or ran < epoch_budget):
            start = time.perf_counter()
            net.train()
            order = train_idx[torch.randperm(len(train_idx))]
            turns = torch.randint(0, 4, (len(order),)) if options.rotate else None
            epoch_loss = 0.0
            for batch, contexts, negatives, weights in prefetched_batches(
                scenes, order, turns, options
            ):
                loss = batch_loss(net, loss_fn, batch, contexts, negatives, device, weights)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if options.clip_max_norm is not None:
                    nn.utils.clip_grad_norm_(net.parameters(), options.clip_max_norm)
                optimizer.step()
                scheduler.step()
                epoch_loss += float(loss.detach()) * len(batch)
            history["train_loss"].append(epoch_loss / len(order))
            history["validation_loss"].append(
                validation_loss(net, loss_fn, val, val_negatives, device)
            )
            history["validation_auc"].append(
                within_scene_auc(scene_scores(net, val, device=device), val.success)
            )
            epoch = history["epochs"]
            history["epochs"] = epoch + 1
            history["epoch_seconds"].append(time.perf_counter() - start)
            history["seconds"] += history["epoch_seconds"][-1]
            if _improves(history, options.stop_on):
                history["best_validation_loss"] = history["validation_loss"][-1]
                history["best_validation_auc"] = history["validation_auc"][-1]
                history["best_epoch"] = epoch
                best_state = _cpu_state(net)
            history["done"] = (
                history["epochs"] >= options.epochs
                or epoch - history["best_epoch"] >= options.stop_after_epochs
            )
            ran += 1
            if checkpoint is not None:
                checkpoint.parent.mkdir(parents=True, exist_ok=True)
                _save_checkpoint(checkpoint, {
                    "model": _cpu_state(net), "best_model": best_state,
                    "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(),
                    "rng": torch.get_rng_state(), "history": history,
                })  # fmt: skip
            if bar is not None:
                bar.update(1)
                bar.set_postfix(train=history["train_loss"][-1], val=history["validation_loss"][-1],
                                auc=history["validation_auc"][-1])  # fmt: skip
    if bar is not None:
        bar.close()
    net = net.cpu()
    net.load_state_dict(best_state)
    return net.eval(), history


def _improves(history: dict, stop_on: str) -> bool:
    """Whether the last epoch beats the best so far: a lower validation loss, or (``stop_on =
    "auc"``) a higher validation AUC."""
    if history["best_epoch"] < 0:
        return True
    if stop_on == "auc":
        return history["validation_auc"][-1] > history["best_validation_auc"]
    return history["validation_loss"][-1] < history["best_validation_loss"]
