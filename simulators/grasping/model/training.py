r"""Training of the grasp ensemble on a generated dataset (``sbi-grasp train``).

A plain loop on top of :mod:`sbi_manifold.inference`'s losses: for a batch of :math:`U` whole
scenes (all :math:`M` grasps of each), the CNN embeds each TSDF once, and the classifier's loss
(:class:`~sbi_manifold.inference.NRELoss`, or ``BNRELoss``) compares

- positives :math:`(S_{jk}, h_{jk}, V_j)`, the simulated tuples, with
- negatives :math:`(S_{jl}, h_{jk}, V_j)`, :math:`l = \pi_j(k) \ne k`, the outcome of another
  trial of the same scene, for a random derangement :math:`\pi_j` of the scene's trials
  drawn afresh at every step,

so the logit converges to :math:`\log r(S \mid h, V) = \log p(S \mid h, V) / p(S \mid V)`.
The scene's grasps are i.i.d. draws of :math:`p(h \mid V_j)`, so for :math:`l \ne k` the
outcome :math:`S_{jl}` is independent of :math:`h_{jk}` given :math:`V_j`, and
:math:`(S_{jl}, h_{jk})` is a draw of :math:`p(S \mid V_j)\, p(h \mid V_j)`: exactly the
negatives of the conditional prior, without sampling it. Shuffling the outcomes rather than
the grasps gives the same pairs and lets the positives and the negatives share each grasp's
features (the hand view of :mod:`simulators.grasping.model.hand_view` is read once per grasp).
(Drawing fresh :math:`h' \sim p(h \mid V_j)` is equivalent in distribution; for the prior
truncated to the grasps V does not rule out it needs rejection sampling with clearance tests,
measured at about 0.25 s per scene of 64 draws, a hundred times the CNN's step.)

With ``negatives="expected"`` the negative of :math:`h_{jk}` is not drawn: since :math:`S` is
binary, its expectation over the scene's other trials :math:`l \ne k` is taken exactly, the two
outcomes weighted by their frequencies among those trials,
:math:`w_1 = (n_j - S_{jk}) / (M - 1)` with :math:`n_j` the scene's successes and
:math:`w_0 = 1 - w_1` (``NRELoss``'s ``marginal_weights``). The expected loss is that of the
drawn negative, with less variance; the validation loss keeps the drawn negatives, so both
choices are measured alike.

Speed (``benchmarks/train_throughput.py``): the volumes are kept in one contiguous float32 (or
float16) tensor, batches are gathered by indexing it, and the only augmentation is one random
quarter turn per scene per epoch, applied to the batch with a few tensor operations instead of
storing four copies of every volume (:mod:`simulators.grasping.model.batches`). The head's first
layer runs once per scene (:class:`~simulators.grasping.model.network.GraspRatioNetwork`). The hand
view of every grasp is read once before the first epoch: neither h nor V needs a gradient in
training, and a quarter turn of the scene leaves the view (read in the grasp's frame) as it is.

Validation and early stopping: each member holds out a share of the scenes (by its seed) and
records, every epoch, their NRE loss against fixed drawn negatives and their within-scene AUC
(:mod:`simulators.grasping.model.ranking`); the epoch kept is the one with the lowest loss, or
with ``stop_on="auc"`` the highest AUC. On the first 1,200 scenes of the Robotiq dataset both
picked the same epoch (``benchmarks/results/training_variants_robotiq_3f_1200.md``). One
member's loop is :func:`~simulators.grasping.model.member.train_member`.

Resuming: each member ``i`` (seed ``seed + i``) writes ``member-i/checkpoint.pt`` after every
epoch (weights, best weights, Adam's state, the scheduler, torch's random state, the history)
and ``member-i/model.*`` when done. A run that is stopped and started again continues from the
last checkpoint and ends with the same weights as an uninterrupted run (one thread, same device).
Weights are saved on the CPU whatever the training device.
"""

from __future__ import annotations

import json
import os
import platform
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

import torch

from sbi_manifold.inference import EnsembleRatioEstimator
from simulators.grasping.data.dataset import GraspDataset
from simulators.grasping.data.shards import read_json, write_json_atomic
from simulators.grasping.hand.version import hand_of_version, trial_version
from simulators.grasping.model.batches import SceneTensors
from simulators.grasping.model.files import load_model, save_model
from simulators.grasping.model.member import train_member
from simulators.grasping.model.network import GraspNetworkConfig
from simulators.grasping.model.options import TrainOptions

__all__ = ["TrainOptions", "recorded_run", "train_member", "train_model"]


def _run_record(options: TrainOptions, config: GraspNetworkConfig, dataset: GraspDataset) -> dict:
    return json.loads(json.dumps({
        "options": asdict(options), "network": config.to_dict(), "data": asdict(dataset.config),
        "data_scenes": len(dataset), "data_grasps": int(dataset.success.size),
        "data_success_rate": float(dataset.success.mean()),
        "data_reasons": dataset.reason_counts(), "data_codes": dataset.codes,
    }))  # fmt: skip


def train_model(
    data: str | os.PathLike,
    out: str | os.PathLike,
    options: TrainOptions | None = None,
    config: GraspNetworkConfig | None = None,
    device: str | torch.device = "cpu",
    epoch_budget: int | None = None,
    show_progress: bool = True,
    allow_incomplete: bool = False,
    log=print,
    members: Sequence[int] | None = None,
    max_scenes: int | None = None,
    trial: str | None = None,
    workers: int = 1,
) -> EnsembleRatioEstimator | None:
    """Train (or resume) the ensemble on a dataset folder and save it to ``out``.

    Member ``i`` trains with seed ``options.seed + i`` (:func:`train_member`, checkpoints in
    ``out/member-i``) and is saved to ``out/member-i`` when done; the ensemble goes to ``out``
    (``files.save_model``) with ``out/train.json`` (options, network, data, per-member
    history, hardware).

    Args:
        epoch_budget: train at most this many epochs (over all members) in this call; the
            ensemble is written only once every member is done, else None is returned.
        allow_incomplete: train on the shards present while a generation is still running
            (the scenes used are recorded in ``train.json``).
        max_scenes: train on the dataset's first ``max_scenes`` scenes alone
            (``GraspDataset``): the same data whatever a running generation has written
            beyond them.
        trial: the trial version the data must have been labelled by (default: the default
            trial of the network's hand ``config.hand``,
            :func:`~simulators.grasping.hand.version.trial_version`); a dataset of another
            trial is refused, and a dataset of another hand always is.
        members: train only these members (e.g. one per process or machine, all writing to
            the same ``out``) and return None; a later call without it loads the finished
            members and writes the ensemble, the same as training them in one call, since
            member ``i`` depends only on its seed ``seed + i`` and the data.
        workers: processes that rebuild the volumes missing from the dataset's cache (one
            shard each at a time; about 0.3 s of CPU a scene) before training starts. The
            weights do not depend on it.

    Raises:
        ValueError: ``out`` holds a training run with other options, network or data; the
            dataset was labelled by another trial or with another hand; ``epoch_budget`` < 1.
    """
    options, config = options or TrainOptions(), config or GraspNetworkConfig()
    if epoch_budget is not None and not epoch_budget >= 1:
        raise ValueError(f"epoch_budget must be >= 1 (or None: no budget), got {epoch_budget}")
    out = Path(out)
    dataset = GraspDataset(
        data, allow_incomplete=allow_incomplete, max_scenes=max_scenes, workers=workers,
        show_progress=show_progress,
    )  # fmt: skip
    labelled = dataset.config.trial_version
    if hand_of_version(labelled) not in (None, config.hand):
        raise ValueError(
            f"the dataset {str(data)!r} holds trials of the hand {hand_of_version(labelled)!r} "
            f"({labelled}); the network is for the hand {config.hand!r}: train with "
            f"--hand {hand_of_version(labelled)} or on that hand's data"
        )
    trial = trial or trial_version(hand=config.hand)
    if dataset.config.trial_version != trial:
        raise ValueError(
            f"the dataset {str(data)!r} was labelled by trial {dataset.config.trial_version}, "
            f"not by trial {trial} (the simulator's, or the one asked for); pass "
            f"--trial-version {dataset.config.trial_version} to train on it all the same"
        )
    run = _run_record(options, config, dataset)
    if members is not None and not set(members) <= set(range(options.ensemble)):
        raise ValueError(f"members must lie in 0..{options.ensemble - 1}, got {list(members)}")
    meta = out / "train.json"
    if meta.is_file() and _holds_training(out):
        previous = recorded_run(read_json(meta))
        # a run recorded before code versions were kept resumes on the same data
        compared = [k for k in run if k in previous or k != "data_codes"]
        if {k: previous.get(k) for k in compared} != {k: run[k] for k in compared}:
            raise ValueError(
                f"{str(out)!r} holds a model trained with other options, network or "
                "data; use another --out or delete it"
            )
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(meta, run)
    log(
        f"training on {len(dataset)} scenes x {dataset.success.shape[1]} grasps "
        f"({int(dataset.success.sum())} successes, {dataset.success.mean():.1%}) on {device}"
    )
    scenes = SceneTensors.from_dataset(dataset, options.volume_dtype)
    trained, histories, budget = [], [], epoch_budget
    for i in range(options.ensemble):
        if members is not None and i not in members:
            continue
        folder = out / f"member-{i}"
        if (folder / "model.json").is_file():
            member, _ = load_model(folder)
            history = json.loads((folder / "history.json").read_text())
            log(f"member {i}: loaded from {folder}")
        else:
            before = _checkpoint_epochs(folder)
            member, history = train_member(
                scenes, options, config, options.seed + i, folder, device, budget, show_progress
            )
            if budget is not None:
                budget -= history["epochs"] - before
            if not history["done"]:
                log(f"member {i}: stopped after epoch {history['epochs']} (resume to go on)")
                return None
            save_model(member, config, folder)
            write_json_atomic(folder / "history.json", history)
            log(
                f"member {i}: {history['epochs']} epochs in {history['seconds']:.0f} s, best "
                f"validation loss {history['best_validation_loss']:.4f} (AUC "
                f"{history['best_validation_auc']:.3f}) at epoch {history['best_epoch'] + 1} "
                f"(chance: ln 2 = 0.6931, AUC 0.5)"
            )
        trained.append(member)
        histories.append(history)
    if members is not None:
        log(f"members {sorted(members)} done; run again without members to write the ensemble")
        return None
    ensemble = EnsembleRatioEstimator(trained).eval()
    save_model(ensemble, config, out, base_rate=run["data_success_rate"])
    run.update(members=histories, hardware=_hardware(device))
    write_json_atomic(meta, run)
    return ensemble


def recorded_run(record: dict) -> dict:
    """A ``train.json`` record with its options completed by the defaults of the fields it
    predates (``stop_on``, say), so that a run recorded before a field existed compares equal
    to one with its default.

    Raises:
        ValueError: the record's options name a field ``TrainOptions`` does not have, or hold a
            value it refuses."""
    if "options" not in record:
        return record
    try:
        options = TrainOptions(**record["options"])
    except (TypeError, ValueError) as err:
        raise ValueError(f"the record's training options are not TrainOptions': {err}") from None
    return {**record, "options": asdict(options)}


def _holds_training(out: Path) -> bool:
    """Whether ``out`` holds trained weights or a checkpoint (a ``train.json`` alone, left by
    a run that failed before its first epoch, holds nothing to protect)."""
    if (out / "model.pt").is_file():
        return True
    return any(
        (m / "checkpoint.pt").is_file() or (m / "model.pt").is_file() for m in out.glob("member-*")
    )


def _checkpoint_epochs(folder: Path) -> int:
    """Epochs recorded in ``folder/checkpoint.pt`` (0 without one)."""
    path = folder / "checkpoint.pt"
    if not path.is_file():
        return 0
    return int(torch.load(path, map_location="cpu", weights_only=True)["history"]["epochs"])


def _hardware(device) -> dict:
    device = torch.device(device)
    name = platform.processor() or platform.machine()
    if device.type == "cuda":
        name = torch.cuda.get_device_name(device)
    return {"device": str(device), "name": name, "torch_threads": torch.get_num_threads(),
            "cpu_count": os.cpu_count(), "torch": torch.__version__}  # fmt: skip
