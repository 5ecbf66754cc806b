r"""Planned grasps replayed 0.1 mm away: which failures could any model have foreseen?

Two models can rank held-out grasps differently (``heldout_scores.py``) and still plan grasps
that succeed equally often (``compare_evaluations.py``). One reason would be a floor set by the
trial itself: a trial is a chaotic map from (h, z) to an outcome (``trial_chaos.py``), so a
planned grasp has a local success probability

.. math::
   \bar p(h, z) = \mathbb{E}_{\delta}\big[\mathbb{1}\{\text{trial}(h \oplus \delta, z)
   \text{ succeeds}\}\big],

where :math:`h \oplus \delta` moves the position by ``eps`` metres along a random direction
and turns the orientation by ``eps`` radians about a random axis. Its one recorded outcome is a
single Bernoulli(:math:`\bar p`) draw. A failure whose replays mostly succeed
(:math:`\hat p \ge 1/2`) was bad luck that no estimator of :math:`p(S = 1 \mid h, z)` could
have avoided; one whose replays all fail is a mistake of the model.

For each of two ``sbi-grasp evaluate --out`` runs of the same scenes (paired, as in
``compare_evaluations.py``), this replays the MAP grasp that the headline counts (the last
attempt, after recomputing) ``--replays`` times, moved by ``eps`` (directions seeded by the
scene seed and the replay index), in the same world as the evaluation (the arm included).
Per model it reports the recorded success, the mean :math:`\hat p` (the success the grasps
would have on average over the trial's noise) and how its failures and successes split; and
the paired difference of :math:`\hat p`, with a 95% bootstrap interval over scenes (one
resample for both models). The unmoved grasps of the first ``--checks`` scenes are replayed as
well: they must give the recorded outcome, or the replays are not those of the evaluation.

Each run's replays are cached per scene in ``runs/map_replays/`` (resumed, and shared by every
pairing of that run). Writes
``benchmarks/results/<name>.{json,md}``:

    python benchmarks/map_replays.py --runs runs/eval-new/test runs/eval-shipped/test \\
        --labels new shipped --scenes 250 --replays 6 --name map_replays_test
"""

from __future__ import annotations

# ruff: noqa: E402
import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from compare_evaluations import SAME, check_paired, load_run
from heldout_scores import paired_bootstrap_interval, save_results
from tqdm import tqdm

from sbi_manifold.rotations import quaternion_multiply
from simulators.grasping.results import paired_difference, wilson_interval
from simulators.grasping.simulator import GraspSimulator

CACHE = Path(__file__).resolve().parent.parent / "runs" / "map_replays"
#: What two runs must share to be paired: ``compare_evaluations.SAME`` less the plan, so that
#: two planners of one model (say, with and without smoothing) pair as two models do.
PAIRED = tuple(key for key in SAME if key != "plan")


def nudged(h, eps: float, rng: np.random.Generator) -> list[float]:
    """h = (x, y, z, qw, qx, qy, qz) moved by ``eps`` m along a random direction and turned by
    ``eps`` rad about a random axis (the direction drawn first, then the axis, each a
    standard normal 3-vector from ``rng``); the quaternion is renormalised."""
    direction, axis = rng.normal(size=3), rng.normal(size=3)
    h = np.asarray(h, dtype=float)
    x = h[:3] + eps * direction / np.linalg.norm(direction)
    axis /= np.linalg.norm(axis)
    turn = np.concatenate([[np.cos(eps / 2)], np.sin(eps / 2) * axis])
    q = np.asarray(quaternion_multiply(turn, h[3:]), dtype=float)
    return [*x.tolist(), *(q / np.linalg.norm(q)).tolist()]


def replay_grasps(h, seed: int, eps: float, replays: int) -> list[list[float]]:
    """The ``replays`` moved copies of one grasp, shape ``(replays, 7)``; replay k draws its
    move from ``default_rng([seed, k])``, so it depends on the scene and k alone."""
    return [nudged(h, eps, np.random.default_rng([seed, k])) for k in range(replays)]


def planned_grasp(record: dict) -> dict:
    """The MAP attempt that an evaluation's headline counts: the last one (after recomputing)."""
    return record["map"]["attempts"][-1]


def paired_runs(a: dict, b: dict, scenes: int) -> list[tuple[dict, dict]]:
    """The first ``scenes`` scenes (in ``a``'s order) that both runs planned with MAP."""
    check_paired(a, b, PAIRED)
    ok_b = {r["seed"]: r for r in b["scenes"] if r["status"] == "ok" and "map" in r}
    pairs = [(r, ok_b[r["seed"]]) for r in a["scenes"]
             if r["status"] == "ok" and "map" in r and r["seed"] in ok_b]  # fmt: skip
    if len(pairs) < scenes:
        raise SystemExit(f"the runs share {len(pairs)} planned scenes, fewer than {scenes}")
    return pairs[:scenes]


def grasp_stats(recorded: np.ndarray, local: np.ndarray) -> dict:
    r"""One model's figures from its recorded outcomes ``(n,)`` (bool) and the replays' success
    shares :math:`\hat p` ``(n,)``. The expected failure :math:`1 - \overline{\hat p}` splits
    into ``loss_firm``, the share of grasps whose replays all fail, and ``loss_mixed``, the
    failures of the grasps whose replays disagree (``mixed`` of them: :math:`0 < \hat p < 1`),
    :math:`\frac1n \sum_{0 < \hat p_i < 1} (1 - \hat p_i)`."""
    fail, ok = ~recorded, recorded
    n_fail, n_ok = int(fail.sum()), int(ok.sum())
    chaos = int((local[fail] >= 0.5).sum())  # failures whose replays mostly succeed
    firm = int((local[fail] == 0).sum())  # failures whose replays all fail
    lucky = int((local[ok] < 0.5).sum())  # successes whose replays mostly fail
    mixed = (local > 0) & (local < 1)  # grasps on a boundary that a move of eps crosses
    return {
        "n": len(recorded),
        "recorded": float(recorded.mean()),
        "recorded_ci": wilson_interval(n_ok, len(recorded)),
        "local": float(local.mean()),
        "failures": n_fail,
        "failures_mostly_succeed": chaos,
        "failures_mostly_succeed_ci": wilson_interval(chaos, n_fail),
        "failures_always_fail": firm,
        "failures_local": float(local[fail].mean()) if n_fail else None,
        "successes_mostly_fail": lucky,
        "successes_local": float(local[ok].mean()) if n_ok else None,
        "mixed": float(mixed.mean()),
        "loss_firm": float((local == 0).mean()),
        "loss_mixed": float((1 - local)[mixed].sum() / len(local)),
    }


def paired_local_difference(a: np.ndarray, b: np.ndarray, draws: int = 2000, seed: int = 0) -> dict:
    r"""Mean of :math:`\hat p_a - \hat p_b` over scenes, with the 95% percentile interval of
    ``draws`` bootstrap resamples of the scenes (seeded;
    ``heldout_scores.paired_bootstrap_interval`` with unit weights)."""
    d = a - b
    ta, tb = (torch.from_numpy(np.ascontiguousarray(x, dtype=np.float64)) for x in (a, b))
    ci = paired_bootstrap_interval(ta, tb, torch.ones_like(ta), draws, seed)
    return {"difference": float(d.mean()), "ci": ci,
            "a_higher": int((d > 0).sum()), "b_higher": int((d < 0).sum())}  # fmt: skip


def cache_folder(run: Path, eps: float, replays: int) -> Path:
    """Where the replays of the grasps of evaluation folder ``run`` are kept."""
    here = run.resolve()
    root = CACHE.parent.parent
    name = str(here.relative_to(root) if here.is_relative_to(root) else here).strip("/")
    return CACHE / f"{name.replace('/', '+')}-eps{eps:g}-k{replays}"


def run_replays(pairs, runs: list[Path], object_set: str, arm, args) -> list[dict]:
    """Per scene ``{"seed", "replays": [[bool] * K, [bool] * K], "checks": [...]}``.

    Each run's replays are cached per scene with the grasp they moved, in
    :func:`cache_folder`; a cached grasp that is not the record's any more (the evaluation
    was run again) is replayed anew."""
    folders = [cache_folder(run, args.eps, args.replays) for run in runs]
    for folder in folders:
        folder.mkdir(parents=True, exist_ok=True)
    out = []
    with GraspSimulator(object_set, arm=arm) as sim:
        for j, pair in enumerate(tqdm(pairs, desc="replaying MAP grasps", unit="scene")):
            seed = pair[0]["seed"]
            row = {"seed": seed, "replays": [], "checks": []}
            scene = None
            for record, folder in zip(pair, folders, strict=True):
                h = planned_grasp(record)["h"]
                path = folder / f"{seed}.json"
                cached = json.loads(path.read_text()) if path.is_file() else {}
                if cached.get("h") != h or (j < args.checks and "check" not in cached):
                    scene = scene or sim.sample_scene(seed)
                    hs = np.asarray(replay_grasps(h, seed, args.eps, args.replays))
                    outcomes = sim.simulate_many(hs, scene)
                    cached = {"seed": seed, "h": h,
                              "replays": [o.reason == "success" for o in outcomes]}  # fmt: skip
                    if j < args.checks:
                        cached["check"] = sim.simulate(np.asarray(h), scene).reason
                    path.write_text(json.dumps(cached))
                row["replays"].append(cached["replays"])
                if j < args.checks:
                    row["checks"].append(cached["check"])
            out.append(row)
    return out


def plan_lines(a: dict, b: dict, labels: list[str]) -> list[str]:
    """A sentence naming the planning options in which the two runs differ (none if none)."""
    keys = [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
    if not keys:
        return []
    la, lb = labels
    return ["", "The plans differ in " + "; ".join(
        f"`{k}`: {a.get(k)} ({la}), {b.get(k)} ({lb})" for k in keys) + "."]  # fmt: skip


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--runs", nargs=2, type=Path, required=True, help="two evaluate --out folders")
    p.add_argument("--labels", nargs=2, required=True, help="names of the two models or planners")
    p.add_argument("--scenes", type=int, default=250, help="paired scenes replayed")
    p.add_argument("--replays", type=int, default=6, help="moved replays per grasp")
    p.add_argument("--eps", type=float, default=1e-4, help="the move (m, and rad)")
    p.add_argument("--checks", type=int, default=20, help="scenes whose unmoved grasp is rerun")
    p.add_argument("--name", default="map_replays")
    args = p.parse_args(argv)
    if args.replays < 1 or not args.eps > 0 or args.scenes < 1:
        raise SystemExit(f"--replays and --scenes must be >= 1 and --eps > 0, got "
                         f"{args.replays}, {args.scenes} and {args.eps}")  # fmt: skip
    a, b = (load_run(f) for f in args.runs)
    pairs = paired_runs(a, b, args.scenes)
    config = a["config"]
    rows = run_replays(pairs, args.runs, config["object_set"], config["arm"], args)
    mismatched = [
        (row["seed"], i, planned_grasp(pair[i])["reason"], got)
        for row, pair in zip(rows, pairs, strict=True)
        for i, got in enumerate(row["checks"])
        if got != planned_grasp(pair[i])["reason"]
    ]
    if mismatched:
        raise SystemExit(
            "unmoved replays differ from the records (seed, run, recorded, now): "
            f"{mismatched[:5]}; the replays are not those of the evaluation"
        )
    stats, local = [], []
    for i in range(2):
        recorded = np.array([planned_grasp(pair[i])["reason"] == "success" for pair in pairs])
        share = np.array([np.mean(row["replays"][i]) for row in rows])
        stats.append(grasp_stats(recorded, share))
        cpu = [t["cpu_seconds"] for pair in pairs for t in pair[i]["map"]["attempts"]]
        stats[-1]["plan_cpu_median"] = float(np.median(cpu))
        local.append(share)
    paired = paired_local_difference(*local)
    recorded = paired_difference([{"a": x["map"], "b": y["map"]} for x, y in pairs], "a", "b")
    la, lb = args.labels
    checks = sum(len(row["checks"]) for row in rows)
    lines = [
        f"# MAP grasps replayed {args.eps:g} away: {la} and {lb} (benchmarks/map_replays.py)",
        "",
        f"Object set `{config['object_set']}`, {len(pairs)} paired scenes from seed "
        f"{config['seed']}, {'the UR5 arm' if config['arm'] else 'floating hand'}"
        f"{' planning with its reach' if config['reach_aware'] else ''}, trial "
        f"`{a['summary'].get('trial_version')}`. Each model's MAP grasp after recomputing, "
        f"replayed {args.replays} times moved by {args.eps:g} m and {args.eps:g} rad; "
        f"p-hat is a grasp's share of successful replays. {checks} unmoved replays all gave "
        "the recorded outcome. 95% Wilson intervals. Plan CPU: the median over the MAP's "
        "attempts as the evaluation recorded it (inflated on a machine shared with other work; "
        "`plan_time.py` measures it alone).",
        *plan_lines(a["config"]["plan"], b["config"]["plan"], args.labels),
        "",
        "| model | n | recorded success | mean p-hat | failures | failures with p-hat >= 0.5 "
        "| failures with p-hat = 0 | successes with p-hat < 0.5 | grasps with 0 < p-hat < 1 "
        "| expected failure: p-hat = 0 + 0 < p-hat < 1 | plan CPU s (median) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for label, s in zip(args.labels, stats, strict=True):
        lo, hi = s["recorded_ci"]
        clo, chi = s["failures_mostly_succeed_ci"]
        lines.append(
            f"| {label} | {s['n']} | {s['recorded']:.1%} ({lo:.1%}-{hi:.1%}) | {s['local']:.1%} "
            f"| {s['failures']} | {s['failures_mostly_succeed']} ({clo:.0%}-{chi:.0%}) "
            f"| {s['failures_always_fail']} | {s['successes_mostly_fail']} | {s['mixed']:.1%} "
            f"| {s['loss_firm']:.1%} + {s['loss_mixed']:.1%} | {s['plan_cpu_median']:.2f} |"
        )
    lo, hi = paired["ci"]
    lines += [
        "",
        f"Paired mean p-hat, {la} minus {lb}: {paired['difference']:+.1%} (95% bootstrap "
        f"interval {lo:+.1%} to {hi:+.1%}); p-hat higher on {paired['a_higher']} scenes for "
        f"{la}, on {paired['b_higher']} for {lb}. The recorded outcomes, paired: "
        f"{recorded['wins']} / {recorded['losses']} scenes won, {recorded['difference']:+.1%} "
        f"({recorded['ci'][0]:+.1%} to {recorded['ci'][1]:+.1%}), McNemar p = "
        f"{recorded['p_value']:.2g}.",
    ]
    payload = {"runs": [str(f) for f in args.runs], "labels": args.labels, "eps": args.eps,
               "replays": args.replays, "scenes": len(pairs), "checks": checks,
               "models": stats, "paired": paired, "recorded_paired": recorded}  # fmt: skip
    save_results(args.name, payload, lines)
    return payload


if __name__ == "__main__":
    main()
