"""Training of the grasp ensemble on a generated dataset (``sbi-grasp train``).

Each member is a :class:`~simulators.grasping.network.GraspRatioNetwork` trained by
:class:`sbi_manifold.inference.ManifoldNRE` on the scene-grouped data: positives are the simulated
tuples (S, h, V), negatives h' ~ p(h | V) are drawn from the conditional prior of the same scene.
Members are trained one after the other with seeds ``seed + i`` and saved when done, so an
interrupted run resumes from the members on disk.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

from sbi_manifold.inference import EnsembleRatioEstimator, ManifoldNRE
from simulators.grasping.context import grasp_manifold
from simulators.grasping.data.dataset import GraspDataset
from simulators.grasping.data.shards import write_json_atomic
from simulators.grasping.network import (
    GraspNetworkConfig,
    GraspRatioNetwork,
    load_model,
    save_model,
)
from simulators.grasping.prior import ContextGraspPrior

__all__ = ["TrainOptions", "train_model"]


@dataclass(frozen=True)
class TrainOptions:
    """Training of the ensemble (see ``ManifoldNRE.train``); member i uses seed ``seed + i``;
    ``rotations``: copies of every scene turned about the vertical (``data.rotate_scenes``)."""

    ensemble: int = 3
    epochs: int = 20
    batch_size: int = 256
    learning_rate: float = 1e-3
    stop_after_epochs: int = 5
    seed: int = 0
    rotations: int = 4


def train_model(
    data: str | os.PathLike,
    out: str | os.PathLike,
    options: TrainOptions | None = None,
    config: GraspNetworkConfig | None = None,
    show_progress: bool = True,
    log=print,
) -> EnsembleRatioEstimator:
    """Train (or resume) the ensemble on a dataset folder and save it to ``out``.

    Each member is trained by ``ManifoldNRE`` on the scene-grouped data (negatives drawn from
    the conditional prior p(h | V)) and saved to ``out/member-i`` when done; members already on
    disk are loaded instead. The ensemble is written to ``out`` (``network.save_model``).

    Raises:
        ValueError: ``out`` holds a training run with other options, network or data.
    """
    options, config = options or TrainOptions(), config or GraspNetworkConfig()
    out = Path(out)
    dataset = GraspDataset(data)
    run = json.loads(
        json.dumps(
            {
                "options": asdict(options),
                "network": config.to_dict(),
                "data": asdict(dataset.config),
            }
        )
    )
    meta = out / "train.json"
    if meta.is_file() and json.loads(meta.read_text()) != run:
        raise ValueError(
            f"{str(out)!r} holds a model trained with other options, network or "
            "data; use another --out or delete it"
        )
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(meta, run)
    theta, x, contexts, index = dataset.simulations(options.rotations)
    turned = (
        f", each also turned by multiples of {360 // options.rotations} degrees "
        f"({len(contexts)} scenes)"
        if options.rotations > 1
        else ""
    )
    log(
        f"training on {len(dataset)} scenes x {dataset.success.shape[1]} grasps "
        f"({int(dataset.success.sum())} successes, {dataset.success.mean():.1%}){turned}"
    )
    trainer = ManifoldNRE(
        ContextGraspPrior(config.prior, config.resolution),
        grasp_manifold(),
        estimator=GraspRatioNetwork(config),
    )
    trainer.append_simulations(theta, x, contexts, context_index=index)
    members = []
    for i in range(options.ensemble):
        folder = out / f"member-{i}"
        if (folder / "model.json").is_file():
            member, _ = load_model(folder)
            log(f"member {i}: loaded from {folder}")
        else:
            member = trainer.train(
                ensemble=1,
                batch_size=options.batch_size,
                learning_rate=options.learning_rate,
                max_epochs=options.epochs,
                stop_after_epochs=options.stop_after_epochs,
                seed=options.seed + i,
                show_progress=show_progress,
            )
            save_model(member, config, folder)
            h = member.history
            log(
                f"member {i}: {h.epochs} epochs in {h.seconds:.0f} s, best validation loss "
                f"{h.best_validation_loss:.4f} at epoch {h.best_epoch + 1} (chance: ln 2 = 0.6931)"
            )
        members.append(member)
    ensemble = EnsembleRatioEstimator(members).eval()
    ensemble.history = [m.history for m in members]
    save_model(ensemble, config, out)
    return ensemble
