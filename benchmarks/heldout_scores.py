"""Grasp models compared on generated scenes that none of them trained on, without simulating.

A dataset's scenes ``[first, first + scenes)`` (``sbi-grasp generate`` writes them in seed
order, and ``sbi-grasp train --scenes N`` trains on the first N) hold 64 simulated prior grasps
each, with their outcomes. On them, for every model (default: the shipped one) and each of its
members:

- the NRE loss of training's validation, positives against K = 4 negatives per grasp (the
  outcomes of other trials of the same scene, one fixed draw shared by all models); ln 2 is
  chance, lower is better;
- the within-scene AUC of log r(S = 1 | h, V): the share of (success, failure) pairs of the same
  scene that the model orders correctly, which is what ranking draws for planning needs;
- top-1: the realised success of the grasp the model ranks first among each scene's 64 (best of
  64 prior draws by r, against the scene's base rate).

These figures separate models that a 250-scene grasp evaluation cannot: the loss is averaged
over every trial, not over one planned grasp per scene. With ``--turns``, each ensemble is also
scored by the mean of its log ratios over the four quarter turns of the scene about the
vertical, (1/4) sum_k log r(S = 1 | R_k h, R_k V) (a test-time use of the symmetry that the
training's augmentation teaches), paired with its plain scores. With ``--by-reason``, each
ensemble's AUC is also given against the failures of each reason alone (collision, no contact,
slipped): which failures the model takes for successes. Writes
``benchmarks/results/heldout_scores.{json,md}``.

    python benchmarks/heldout_scores.py --data runs/train-8k --first 1800 --scenes 200 \\
        --models shipped runs/model-1800
"""

# ruff: noqa: E402
import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse
import json
from dataclasses import asdict
from pathlib import Path

import torch

from sbi_manifold.inference import EnsembleRatioEstimator, NRELoss
from simulators.grasping.data.dataset import GraspDataset
from simulators.grasping.data.shards import read_config
from simulators.grasping.hand.trial import REASONS
from simulators.grasping.model.batches import SceneTensors, rotate_batch, scene_negatives
from simulators.grasping.model.files import load_model, pretrained_model_path
from simulators.grasping.model.ranking import scene_pair_counts, scene_scores, within_scene_auc
from simulators.grasping.model.steps import validation_loss

RESULTS = Path(__file__).parent / "results"


def paired_bootstrap_interval(
    a: torch.Tensor, b: torch.Tensor, weight: torch.Tensor, draws: int = 2000, seed: int = 0
) -> tuple[float, float]:
    r"""The 95% percentile interval of :math:`\sum_u (a_u - b_u) / \sum_u w_u` over ``draws``
    bootstrap resamples of the scenes u (seeded; one resample serves both a and b, so the scene
    to scene spread cancels). ``a``, ``b``, ``weight``: ``(U,)`` float64."""
    generator = torch.Generator().manual_seed(seed)
    idx = torch.randint(len(weight), (draws, len(weight)), generator=generator)
    diff = (a[idx].sum(1) - b[idx].sum(1)) / weight[idx].sum(1)
    low, high = torch.quantile(diff, torch.tensor([0.025, 0.975], dtype=torch.float64))
    return float(low), float(high)


def paired_auc_difference(
    base: torch.Tensor, other: torch.Tensor, success: torch.Tensor, draws: int = 2000, seed: int = 0
) -> dict:
    """``AUC(other) - AUC(base)`` on the same scenes, with a 95% percentile interval from
    ``draws`` bootstrap resamples of the scenes (one resample serves both models, so the scene
    to scene spread cancels), and the scenes each model orders better. ``base``, ``other``:
    ``(U, M)`` scores; ``success``: ``(U, M)``."""
    right_a, pairs = scene_pair_counts(base, success)
    right_b, _ = scene_pair_counts(other, success)
    has = pairs > 0
    return {
        "difference": float((right_b.sum() - right_a.sum()) / pairs.sum()),
        "ci": list(paired_bootstrap_interval(right_b, right_a, pairs, draws, seed)),
        "draws": draws, "seed": seed,
        "scenes_better": int((right_b[has] > right_a[has]).sum()),
        "scenes_worse": int((right_b[has] < right_a[has]).sum()),
        "scenes_with_pairs": int(has.sum()),
    }  # fmt: skip


def model_rows(
    name: str,
    folder: Path,
    scenes: SceneTensors,
    negatives: torch.Tensor,
    keep: dict | None = None,
    turns: dict | None = None,
) -> list:
    """The table's rows of one model: its ensemble, then each member. ``keep``, if given,
    receives the ensemble's ``(U, M)`` scores under ``name``; ``turns``, if given, receives
    those of the ensemble averaged over the four quarter turns (:func:`turned_scores`), and
    the ensemble's row gains their AUC and top-1."""
    estimator, _ = load_model(folder)
    members = list(estimator.estimators) if isinstance(estimator, EnsembleRatioEstimator) else []
    rows = []
    parts = [("ensemble", estimator)] + [(f"member {i}", m) for i, m in enumerate(members)]
    for label, est in parts:
        row, scores = score_row(name, label, est, scenes, negatives)
        if keep is not None and label == "ensemble":
            keep[name] = scores
        if turns is not None and label == "ensemble":
            turns[name] = turned_scores(est, scenes, scores)
            row["turns_auc"] = within_scene_auc(turns[name], scenes.success)
            row["turns_top1_success"] = top1_success(turns[name], scenes.success)
            print(f"{name} ensemble, 4 turns: auc {row['turns_auc']:.4f}", flush=True)
        rows.append(row)
    return rows


def turned_scores(estimator, scenes: SceneTensors, plain: torch.Tensor) -> torch.Tensor:
    """``(U, M)``: the mean over k = 0..3 of log r(S = 1 | R_k h, R_k V), the scenes turned by
    ``batches.rotate_batch``; ``plain`` holds the scores of k = 0."""
    total = plain.double().clone()
    for k in (1, 2, 3):
        turned = rotate_batch(scenes, torch.full((len(scenes),), k))
        total += scene_scores(estimator, turned).double()
    return (total / 4).to(plain.dtype)


def auc_by_reason(scores: torch.Tensor, success: torch.Tensor, reason: torch.Tensor) -> dict:
    """For each failure reason r that occurs, the within-scene AUC of the successes against
    the failures of reason r alone (the pairs of the module docstring with j failing for
    reason r), and the share of the failures that r makes. ``scores``, ``success``, ``reason``
    (indices into ``REASONS``): ``(U, M)``."""
    out = {}
    failures = int((success == 0).sum())
    for r, name in enumerate(REASONS):
        if name == "success" or not bool(((success == 0) & (reason == r)).any()):
            continue  # reasons no trial of these scenes gave (the arm's, for a floating hand)
        right = pairs = 0.0
        for s, y, c in zip(scores, success.bool(), reason, strict=True):
            pos, neg = s[y], s[~y & (c == r)]
            diff = pos[:, None] - neg[None, :]
            right += float((diff > 0).sum() + 0.5 * (diff == 0).sum())
            pairs += float(len(pos) * len(neg))
        share = int(((success == 0) & (reason == r)).sum()) / max(failures, 1)
        out[name] = {"auc": right / pairs if pairs else float("nan"), "pairs": pairs,
                     "share_of_failures": share}  # fmt: skip
    return out


def top1_success(scores: torch.Tensor, success: torch.Tensor) -> float:
    """The mean realised success of each scene's top-scored grasp; ``(U, M)`` both."""
    return float(success.gather(1, scores.argmax(dim=1)[:, None]).mean())


def score_row(
    name: str, part: str, estimator, scenes: SceneTensors, negatives: torch.Tensor
) -> tuple[dict, torch.Tensor]:
    """One row of the table (NRE loss, within-scene AUC, top-1 success) for one estimator,
    printed, and its ``(U, M)`` scores."""
    scores = scene_scores(estimator, scenes)
    row = {
        "model": name, "part": part,
        "nre_loss": validation_loss(estimator, NRELoss(), scenes, negatives, "cpu"),
        "auc": within_scene_auc(scores, scenes.success),
        "top1_success": top1_success(scores, scenes.success),
    }  # fmt: skip
    print(f"{name} {part}: " + ", ".join(f"{k} {v:.4f}" for k, v in row.items()
                                         if isinstance(v, float)), flush=True)  # fmt: skip
    return row, scores


def heldout_scenes(data: str, first: int, scenes: int, seed: int = 0):
    """``(dataset, scenes [first, first + scenes) as SceneTensors, their K = 4 negatives)``."""
    dataset = GraspDataset(
        data, allow_incomplete=True, max_scenes=first + scenes, first_scene=first
    )
    held = SceneTensors.from_dataset(dataset)
    negatives = scene_negatives(held.success[..., None], k=4,
                                generator=torch.Generator().manual_seed(seed))  # fmt: skip
    return dataset, held, negatives


def save_results(name: str, payload: dict, lines: list[str]) -> None:
    """``benchmarks/results/<name>.json`` (``payload``) and ``.md`` (``lines``), printed."""
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{name}.json").write_text(json.dumps(payload, indent=2))
    (RESULTS / f"{name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def epochs_cell(epochs: int, best_epoch: int) -> str:
    """A table's "epochs (best)" cell: the epochs run and the kept one, counted from one as
    the model card and the training log count it (``best_epoch`` is the record's, from 0)."""
    return f"{epochs} ({best_epoch + 1})"


def paired_table(pairs: list[dict]) -> list[str]:
    """Markdown lines of paired AUC differences (entries of :func:`paired_auc_difference` with
    their ``model``)."""
    lines = [
        "| model | AUC difference (95% CI) | scenes better / worse (of those with pairs) |",
        "|---|---|---|",
    ]
    for c in pairs:
        lines.append(f"| {c['model']} | {c['difference']:+.3f} ({c['ci'][0]:+.3f} to "
                     f"{c['ci'][1]:+.3f}) | {c['scenes_better']} / {c['scenes_worse']} "
                     f"(of {c['scenes_with_pairs']}) |")  # fmt: skip
    return lines


def _same_scenes(a: dict, b: dict) -> bool:
    """Whether two dataset configs make the same scenes in the same order (the same objects and
    seed; the trial, the grasps per scene and the size may differ)."""
    keys = ("object_set", "seed", "object_scale", "fit_objects")
    return all(a.get(k) == b.get(k) for k in keys)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--data", required=True, help="dataset folder (sbi-grasp generate)")
    p.add_argument("--first", type=int, required=True, help="first held-out scene")
    p.add_argument("--scenes", type=int, default=200, help="held-out scenes")
    p.add_argument("--models", nargs="+", default=["shipped"], help="folders, or 'shipped'")
    p.add_argument("--seed", type=int, default=0, help="seed of the negatives")
    p.add_argument(
        "--turns",
        action="store_true",
        help="also score each ensemble averaged over the scene's 4 quarter turns",
    )
    p.add_argument(
        "--by-reason",
        action="store_true",
        help="also each ensemble's AUC against the failures of each reason alone",
    )
    p.add_argument("--name", default="heldout_scores")
    args = p.parse_args()
    torch.set_num_threads(1)
    dataset, scenes, negatives = heldout_scenes(args.data, args.first, args.scenes, args.seed)
    reason = torch.as_tensor(dataset.reason.astype("int64"))
    rows, seen, ensembles = [], [], {}
    turned = {} if args.turns else None
    data = asdict(read_config(Path(args.data)))
    for name in args.models:
        folder = pretrained_model_path() if name == "shipped" else Path(name)
        train = json.loads((folder / "train.json").read_text())
        label = f"{name} ({train['data_scenes']} training scenes)"
        if _same_scenes(train["data"], data) and args.first < train["data_scenes"]:
            seen.append(
                name
            )  # its first scenes are these scenes (its labels may be another trial's)
        rows += model_rows(label, folder, scenes, negatives, keep=ensembles, turns=turned)
    base = float(scenes.success.mean())
    labels = list(ensembles)
    paired = [
        {"base": labels[0], "model": label,
         **paired_auc_difference(ensembles[labels[0]], ensembles[label], scenes.success,
                                 seed=args.seed)}
        for label in labels[1:]
    ]  # fmt: skip
    turn_pairs = [
        {"base": label, "model": f"{label}, 4 turns",
         **paired_auc_difference(ensembles[label], turned[label], scenes.success, seed=args.seed)}
        for label in (turned or {})
    ]  # fmt: skip
    by_reason = {label: auc_by_reason(ensembles[label], scenes.success, reason)
                 for label in labels} if args.by_reason else {}  # fmt: skip
    payload = {"data": args.data, "first": args.first, "scenes": len(scenes), "base_rate": base,
               "negatives_seed": args.seed, "rows": rows, "paired_auc": paired,
               "paired_turns_auc": turn_pairs, "auc_by_reason": by_reason}  # fmt: skip
    lines = [
        "# Held-out scores (benchmarks/heldout_scores.py)",
        "",
        f"Scenes {args.first} to {args.first + len(scenes) - 1} of `{args.data}` (seed order; "
        + (
            f"**trained on by {', '.join(seen)}**: the same scene seeds opened its training data"
            if seen
            else "no model trained on them"
        )
        + f"), {scenes.success.shape[1]} prior grasps each, base success "
        f"rate {base:.1%}. NRE loss against 4 negatives per grasp (ln 2 = 0.6931 is chance); "
        "AUC of log r(S = 1 | h, V) over the (success, failure) pairs of each scene; top-1: the "
        "realised success of the grasp ranked first of its scene's 64.",
        "",
        "| model | part | NRE loss | within-scene AUC | top-1 success |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r['model']} | {r['part']} | {r['nre_loss']:.4f} | {r['auc']:.3f} | "
                     f"{r['top1_success']:.1%} |")  # fmt: skip
    if paired:
        lines += [
            "",
            f"Paired on the same scenes, ensembles against {labels[0]}: the AUC difference with "
            f"a 95% interval from {paired[0]['draws']} bootstrap resamples of the scenes "
            f"(seed {args.seed}), and the scenes whose pairs each model orders better.",
            "",
        ] + paired_table(paired)
    if turn_pairs:
        by_model = {r["model"]: r for r in rows if r["part"] == "ensemble"}
        lines += [
            "",
            "Each ensemble scored by the mean of its log ratios over the scene's four quarter "
            "turns about the vertical, against its plain scores (the first table's), paired as "
            "above:",
            "",
            "| model | AUC, plain | AUC, 4 turns | top-1, plain | top-1, 4 turns |",
            "|---|---|---|---|---|",
        ]
        for c in turn_pairs:
            r = by_model[c["base"]]
            lines.append(f"| {c['base']} | {r['auc']:.3f} | {r['turns_auc']:.3f} | "
                         f"{r['top1_success']:.1%} | {r['turns_top1_success']:.1%} |")  # fmt: skip
        lines += [""] + paired_table(turn_pairs)
    if by_reason:
        reasons = list(next(iter(by_reason.values())))
        lines += [
            "",
            "Each ensemble's AUC of the successes against the failures of one reason alone "
            "(the failures' share of that reason in brackets): which failures it takes for "
            "successes.",
            "",
            "| model | " + " | ".join(reasons) + " |",
            "|---|" + "---|" * len(reasons),
        ]
        for label, cells in by_reason.items():
            row = [f"{c['auc']:.3f} ({c['share_of_failures']:.0%})" for c in cells.values()]
            lines.append(f"| {label} | " + " | ".join(row) + " |")
    save_results(args.name, payload, lines)


if __name__ == "__main__":
    main()
