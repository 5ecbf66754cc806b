"""Saving and loading trained ratio estimators (single networks and ensembles).

A checkpoint is one ``torch.save`` file holding only plain types and tensors, so it loads with
``torch.load(..., weights_only=True)`` (no pickled code is executed):

``{"format": "sbi_manifold.ratio_estimator", "version": 2, "spec": ..., "state_dict": ...,
"history": ..., "digest": ...}``

``digest`` is the SHA-256 of the state dict (every tensor's name, dtype, shape and bytes, in
order) and of the architecture description; :func:`load_estimator` recomputes it and rejects a
file whose tensors were altered (flipped bytes inside a tensor would otherwise load silently
and give wrong ratios). Files of version 1 (no digest) still load. Files are written atomically
(:func:`sbi_manifold.utils.atomic_write`), and load on any device (``device=``).

``spec`` describes the architecture: the manifold as a list of factors, the estimator's class,
shapes and, for :class:`~sbi_manifold.nn.RatioNetwork`, its :class:`RatioNetworkConfig`; an
ensemble's spec lists its members'. A :class:`RatioNetwork` without user embedding nets is
rebuilt from its spec alone; any other estimator is loaded into a ``template`` of the same
architecture, and a template whose spec differs from the file's is rejected with the differing
fields named.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import torch

from sbi_manifold.estimator import RatioEstimator
from sbi_manifold.inference.ensemble import EnsembleRatioEstimator
from sbi_manifold.inference.training import TrainingHistory
from sbi_manifold.manifolds import Euclidean, Product, Quaternion, Sphere
from sbi_manifold.nn import RatioNetwork, RatioNetworkConfig
from sbi_manifold.utils.io import atomic_write

__all__ = [
    "save_estimator",
    "load_estimator",
    "estimator_spec",
    "manifold_spec",
    "state_digest",
]

FORMAT = "sbi_manifold.ratio_estimator"
VERSION = 2
READABLE_VERSIONS = (1, 2)


def manifold_spec(manifold: Any) -> dict:
    """Plain description ``{"product": bool, "factors": [[kind, D], ...]}`` of a manifold."""
    factors = []
    for factor in manifold.factors:
        if isinstance(factor, Quaternion):
            factors.append(["quaternion", 4])
        elif isinstance(factor, Sphere):
            factors.append(["sphere", int(factor.D)])
        elif isinstance(factor, Euclidean):
            factors.append(["euclidean", int(factor.D)])
        else:
            raise ValueError(f"cannot describe manifold factor {factor!r} in a checkpoint.")
    return {"product": isinstance(manifold, Product), "factors": factors}


def manifold_from_spec(spec: dict) -> Any:
    """Inverse of :func:`manifold_spec`."""
    build = {
        "quaternion": lambda d: Quaternion(),
        "sphere": lambda d: Sphere(d - 1),
        "euclidean": lambda d: Euclidean(d),
    }
    factors = [build[kind](int(d)) for kind, d in spec["factors"]]
    return Product(*factors) if spec["product"] else factors[0]


def estimator_spec(estimator: RatioEstimator) -> dict:
    """Plain description of an estimator's architecture (see the module docstring)."""
    if isinstance(estimator, EnsembleRatioEstimator):
        spec = {
            "class": "EnsembleRatioEstimator",
            "members": [estimator_spec(e) for e in estimator.estimators],
        }
        if estimator.combine != "ratio":  # absent in files written before the option
            spec["combine"] = estimator.combine
        return spec
    if not isinstance(estimator, RatioEstimator):
        raise ValueError(f"estimator must be a RatioEstimator, got {type(estimator).__name__}.")
    spec = {
        "class": type(estimator).__name__,
        "manifold": manifold_spec(estimator.manifold),
        "x_shape": list(estimator.x_shape),
        "context_shape": None if estimator.context_shape is None else list(estimator.context_shape),
        "embedding_dim": int(estimator.embedding_dim),
    }
    if isinstance(estimator, RatioNetwork):
        spec["config"] = estimator.config.to_dict()
    return spec


def _history_to_plain(history: Any) -> Any:
    if history is None:
        return None
    if isinstance(history, list):
        return [_history_to_plain(h) for h in history]
    return history.to_dict() if hasattr(history, "to_dict") else None


def _history_from_plain(history: Any) -> Any:
    if history is None:
        return None
    if isinstance(history, list):
        return [_history_from_plain(h) for h in history]
    return TrainingHistory(**history)


def state_digest(state_dict: dict[str, torch.Tensor], spec: dict) -> str:
    """SHA-256 (hex) of a state dict's names, dtypes, shapes and bytes and of ``spec``."""
    h = hashlib.sha256(json.dumps(spec, sort_keys=True).encode())
    for name, value in state_dict.items():
        if not isinstance(value, torch.Tensor):
            raise ValueError(f"state_dict entry {name!r} is not a tensor.")
        t = value.detach().cpu().contiguous()
        h.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def save_estimator(estimator: RatioEstimator, path: str | os.PathLike) -> None:
    """Write ``estimator`` (weights, fitted statistics, architecture, history, digest) to
    ``path``, atomically."""
    spec = estimator_spec(estimator)
    state = {k: v.detach().cpu() for k, v in estimator.state_dict().items()}
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "spec": spec,
        "state_dict": state,
        "history": _history_to_plain(getattr(estimator, "history", None)),
        "digest": state_digest(state, spec),
    }
    with atomic_write(Path(path)) as f:
        torch.save(payload, f)


def _build_from_spec(spec: dict) -> RatioEstimator:
    if spec["class"] == "EnsembleRatioEstimator":
        members = [_build_from_spec(s) for s in spec["members"]]
        return EnsembleRatioEstimator(members, combine=spec.get("combine", "ratio"))
    if spec["class"] != "RatioNetwork" or "config" not in spec:
        raise ValueError(
            f"the checkpoint holds a {spec['class']}, which cannot be rebuilt from the file: "
            "pass template=<an estimator of the same architecture>."
        )
    if spec["config"].get("custom_embedding"):
        raise ValueError(
            "the checkpoint's RatioNetwork uses user embedding nets, which cannot be rebuilt "
            "from the file: pass template=<a RatioNetwork with the same embedding nets>."
        )
    try:
        config = RatioNetworkConfig.from_dict(spec["config"])
        manifold = manifold_from_spec(spec["manifold"])
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"the checkpoint's architecture description is invalid: {err}") from err
    return RatioNetwork.from_config(manifold, config)


def _differences(expected: Any, found: Any, where: str = "") -> list[str]:
    if isinstance(expected, dict) and isinstance(found, dict):
        out = []
        for key in sorted(set(expected) | set(found)):
            out += _differences(expected.get(key), found.get(key), f"{where}.{key}".lstrip("."))
        return out
    if isinstance(expected, list) and isinstance(found, list) and len(expected) == len(found):
        out = []
        for i, (a, b) in enumerate(zip(expected, found, strict=True)):
            out += _differences(a, b, f"{where}[{i}]")
        return out
    return [] if expected == found else [f"{where}: file has {found!r}, template has {expected!r}"]


def _read(path: Path) -> dict:
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {str(path)!r} does not exist.")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many kinds for truncated or foreign files
        raise ValueError(
            f"checkpoint {str(path)!r} is corrupt or not a torch file: {type(err).__name__}: {err}"
        ) from err
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ValueError(f"{str(path)!r} is not an sbi_manifold ratio-estimator checkpoint.")
    if payload.get("version") not in READABLE_VERSIONS:
        raise ValueError(
            f"checkpoint {str(path)!r} has format version {payload.get('version')!r}; this "
            f"version of sbi_manifold reads versions {list(READABLE_VERSIONS)}."
        )
    for key in ("spec", "state_dict") + (("digest",) if payload["version"] >= 2 else ()):
        if key not in payload:
            raise ValueError(f"checkpoint {str(path)!r} has no {key!r} entry.")
    for key in ("spec", "state_dict"):
        if not isinstance(payload[key], dict):
            raise ValueError(
                f"checkpoint {str(path)!r} is corrupt: its {key!r} entry is a "
                f"{type(payload[key]).__name__}, not a dict."
            )
    if payload["version"] >= 2:
        try:
            found = state_digest(payload["state_dict"], payload["spec"])
        except (ValueError, TypeError, RuntimeError) as err:
            raise ValueError(f"checkpoint {str(path)!r} is corrupt: {err}") from err
        if found != payload["digest"]:
            raise ValueError(
                f"checkpoint {str(path)!r} is corrupt: the digest of its tensors "
                f"({found[:12]}...) differs from the one stored when it was written "
                f"({str(payload['digest'])[:12]}...); the file was altered after saving."
            )
    return payload


def load_estimator(
    path: str | os.PathLike,
    template: RatioEstimator | None = None,
    device: torch.device | str | None = None,
) -> RatioEstimator:
    """Load an estimator written by :func:`save_estimator`.

    Args:
        path: the checkpoint file.
        template: an estimator with the same architecture to load the weights into (required
            for estimators with user embedding nets or of other classes); its weights are
            overwritten.
        device: where the estimator goes (``"cpu"``, ``"cuda"``, ...); default: the CPU for a
            rebuilt estimator, the template's device for a template.

    Returns:
        The estimator in eval mode, with ``history`` restored.

    Raises:
        FileNotFoundError: no such file.
        ValueError: a corrupt or foreign file, or a template that does not match the file.
    """
    path = Path(path)
    payload = _read(path)
    spec = payload["spec"]
    if template is None:
        try:
            estimator = _build_from_spec(spec)
        except (KeyError, TypeError) as err:
            raise ValueError(
                f"checkpoint {str(path)!r}: its architecture description is invalid: "
                f"{type(err).__name__}: {err}"
            ) from err
    else:
        diff = _differences(estimator_spec(template), spec)
        if diff:
            raise ValueError(
                f"checkpoint {str(path)!r} does not match the template: " + "; ".join(diff)
            )
        estimator = template
    try:
        estimator.load_state_dict(payload["state_dict"], strict=True)
    except RuntimeError as err:
        raise ValueError(
            f"checkpoint {str(path)!r}: the weights do not fit the architecture: {err}"
        ) from err
    try:
        estimator.history = _history_from_plain(payload.get("history"))
    except (TypeError, ValueError) as err:
        raise ValueError(
            f"checkpoint {str(path)!r}: its training history is invalid: {err}"
        ) from err
    if isinstance(estimator, EnsembleRatioEstimator) and isinstance(estimator.history, list):
        for member, history in zip(estimator.estimators, estimator.history, strict=False):
            member.history = history
    if device is not None:
        estimator = estimator.to(torch.device(device))
    return estimator.eval()
