r"""The files of a trained grasp model: ``model.pt`` (weights, history) and ``model.json``
(architecture, ensemble size, the training data's base rate) in one folder, and where the
shipped ensemble lies.

``save_model`` writes both atomically. ``model.json`` carries ``weights``, the digest of the
tensors in ``model.pt`` (:func:`sbi_manifold.inference.checkpoint.state_digest`), and
``digest``, the SHA-256 of its own other fields in canonical JSON: ``load_model`` recomputes
both, so an edited setting (the prior's concentration or margin, the base rate) or weights
from another model are an error that names the file, where they would plan differently
without a word. ``model.pt`` is read with ``torch.load(..., weights_only=True)``.

A folder written before ``model.json`` carried the base rate and the digests still loads; its
base rate is then read from ``train.json`` (:func:`model_base_rate`), which must be there.

``model.json`` may also hold the calibration of the predicted success of planned grasps, fitted
on held-out scenes (``calibration``; :func:`write_calibration` adds it to a saved model and
renews the digest, :func:`model_calibration` reads it).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from importlib import resources
from pathlib import Path

from sbi_manifold.inference import (
    EnsembleRatioEstimator,
    RatioEstimator,
    load_estimator,
    save_estimator,
)
from sbi_manifold.inference.checkpoint import estimator_spec, state_digest
from simulators.grasping.data.shards import read_json, write_json_atomic
from simulators.grasping.hand.hands import DEFAULT_HAND, get_hand
from simulators.grasping.model.calibration import SuccessCalibration
from simulators.grasping.model.network import GraspNetworkConfig, GraspRatioNetwork

__all__ = [
    "save_model",
    "load_model",
    "model_base_rate",
    "model_calibration",
    "write_calibration",
    "pretrained_model_path",
    "weights_digest",
]


def pretrained_model_path(hand: str = DEFAULT_HAND) -> Path:
    """The folder of the ensemble shipped for ``hand`` (package data
    ``simulators/grasping/models/grasp`` for the Robotiq 3F, ``models/<hand>`` for another).

    Raises:
        ValueError: an unknown hand (the message lists the known ones).
    """
    get_hand(hand)
    folder = "grasp" if hand == DEFAULT_HAND else hand
    return Path(str(resources.files("simulators.grasping") / "models" / folder))


def weights_digest(estimator: RatioEstimator) -> str:
    """The digest of ``estimator``'s tensors and architecture, as ``model.json`` stores it under
    ``weights``: two estimators with the same digest score every (h, V) alike."""
    state = {k: v.detach().cpu() for k, v in estimator.state_dict().items()}
    return state_digest(state, estimator_spec(estimator))


def _meta_digest(meta: dict) -> str:
    fields = {k: v for k, v in meta.items() if k != "digest"}
    return hashlib.sha256(json.dumps(fields, sort_keys=True).encode()).hexdigest()


def _check_base_rate(value, where: str) -> float:
    if not isinstance(value, (int, float)) or not 0.0 < float(value) < 1.0:
        raise ValueError(f"{where}: the base rate p(S = 1) must be in (0, 1), got {value!r}")
    return float(value)


def _template(config: GraspNetworkConfig, size: int | None) -> RatioEstimator:
    """A bare network (``size`` None) or an ensemble of ``size`` members."""
    if size is None:
        return GraspRatioNetwork(config)
    return EnsembleRatioEstimator([GraspRatioNetwork(config) for _ in range(size)])


def save_model(
    estimator: RatioEstimator,
    config: GraspNetworkConfig,
    path: str | os.PathLike,
    base_rate: float | None = None,
) -> Path:
    """Write a trained network or ensemble to the folder ``path``: ``model.pt`` (weights,
    history) and ``model.json`` (architecture; ensemble size, null for a bare network; the
    base rate p(S = 1) of its training data, or null; the digests of the module docstring);
    both written atomically."""
    root = Path(path)
    root.mkdir(parents=True, exist_ok=True)
    size = len(estimator) if isinstance(estimator, EnsembleRatioEstimator) else None
    if base_rate is not None:
        base_rate = _check_base_rate(base_rate, "save_model")
    tmp = root / "model.pt.tmp"
    save_estimator(estimator, tmp)
    os.replace(tmp, root / "model.pt")
    meta = {
        "config": config.to_dict(),
        "ensemble": size,
        "base_rate": base_rate,
        "weights": weights_digest(estimator),
    }
    write_json_atomic(root / "model.json", {**meta, "digest": _meta_digest(meta)})
    return root


def load_model(path: str | os.PathLike) -> tuple[RatioEstimator, GraspNetworkConfig]:
    """Read a folder written by :func:`save_model`; returns ``(estimator (eval), config)``.

    Raises:
        FileNotFoundError: ``model.json`` or ``model.pt`` is missing.
        ValueError: a file is corrupt, ``model.json`` was edited after saving, or the weights
            are not those it was saved with.
    """
    root = Path(path)
    meta_file = root / "model.json"
    if not meta_file.is_file():
        raise FileNotFoundError(f"model folder {str(root)!r} has no model.json (train first)")
    meta = read_json(meta_file)
    if "digest" in meta and meta["digest"] != _meta_digest(meta):
        raise ValueError(
            f"{str(meta_file)!r} was edited after it was saved: its settings no longer match "
            "its digest (a changed prior or base rate would plan differently); restore it"
        )
    try:
        config = GraspNetworkConfig.from_dict(meta["config"])
        size = None if meta["ensemble"] is None else int(meta["ensemble"])
    except (ValueError, KeyError, TypeError) as err:
        raise ValueError(f"{str(meta_file)!r} is corrupt: {err}") from err
    estimator = load_estimator(root / "model.pt", template=_template(config, size))
    if "weights" in meta and meta["weights"] != weights_digest(estimator):
        raise ValueError(
            f"{str(root / 'model.pt')!r} holds other weights than {str(meta_file)!r} was "
            "saved with (files of two models mixed in one folder)"
        )
    return estimator, config


def model_base_rate(path: str | os.PathLike) -> float:
    """The base rate p(S = 1) of a model's training data, which turns its log ratios into a
    success probability: ``model.json``'s, or for a folder saved before it kept one,
    ``train.json``'s ``data_success_rate``.

    Raises:
        FileNotFoundError: neither file has it and ``train.json`` is missing.
        ValueError: a file is not valid JSON, or the rate is missing or outside (0, 1).
    """
    root = Path(path)
    meta = read_json(root / "model.json")
    if meta.get("base_rate") is not None:
        return _check_base_rate(meta["base_rate"], str(root / "model.json"))
    train = root / "train.json"
    if not train.is_file():
        raise FileNotFoundError(
            f"{str(train)!r} does not exist: the model's base rate p(S = 1), which its success "
            "probabilities need, is neither in model.json nor there"
        )
    run = read_json(train)
    if "data_success_rate" not in run:
        raise ValueError(f"{str(train)!r} has no 'data_success_rate' (the model's base rate)")
    rate = run["data_success_rate"]
    if isinstance(rate, float) and math.isnan(rate):
        raise ValueError(f"{str(train)!r}: data_success_rate is NaN")
    return _check_base_rate(rate, str(train))


def write_calibration(path: str | os.PathLike, calibration: SuccessCalibration) -> Path:
    """Store ``calibration`` in the ``model.json`` of the saved model ``path`` (replacing one
    stored before) and renew its digest; the weights are not touched.

    Raises:
        FileNotFoundError, ValueError: as :func:`load_model` (the folder is checked first).
    """
    load_model(path)
    root = Path(path)
    meta = {k: v for k, v in read_json(root / "model.json").items() if k != "digest"}
    meta["calibration"] = calibration.to_dict()
    write_json_atomic(root / "model.json", {**meta, "digest": _meta_digest(meta)})
    return root


def model_calibration(path: str | os.PathLike) -> SuccessCalibration | None:
    """The calibration stored in ``model.json`` (None: the model has none).

    Raises:
        ValueError: the stored calibration is corrupt (the message names the file).
    """
    meta_file = Path(path) / "model.json"
    data = read_json(meta_file).get("calibration")
    if data is None:
        return None
    return SuccessCalibration.from_dict(data, where=f"{str(meta_file)!r}'s calibration")
