"""Convergence of the grasp trial: do its labels stay the same when the solver is refined?

On the (h, z) pairs of ``trial_pairs.py`` (test scenes; half prior draws, half grasps planned
by the shipped model), every candidate trial runs every pair. A candidate is a model of the
hand (how the fingers press once closed, how the hand lifts, the success rule) at some
numerics (time step, solver iterations). Each model has a **reference**: the same model at
1/960 s and 150 iterations, checked against its **refinement** at 1/1920 s (the reference has
converged when that halving changes at most 3% of its labels). Per candidate:

- agreement: the share of pairs whose label (success or not) equals the reference's, on
  prior draws and on planned grasps separately;
- CPU ms per trial (``time.process_time`` of the worker) and its ratio to the yardstick
  (``yardstick.py``: 2,000 steps of 12 boxes settling on a plane, measured in the same run);
- creep: the median over successes of the object's displacement in the hand during the hold,
  divided by the hold time (mm/s);
- stress (where run): the share of successes that still meet the trial's own success rule
  after 2 s more of holding and after 0.5 s of 1 g sideways in each of 4 directions.

Success rules are applied to the measured ``Hold`` (``TrialConfig.held``), so one run of a
model gives its labels under every rule in ``RULES``. Results are cached per candidate and
pair in runs/trial_convergence/ (the study is long: a killed run resumes where it stopped).
Writes benchmarks/results/trial_convergence.{json,md,png}. Run:

    .venv/bin/python benchmarks/trial_convergence.py [--pairs 520] [--motor-pairs 200]
        [--refinement-pairs 120] [--workers 2]

``--cost-only --side-by-side 60`` times the former trial and the default alone, side by side
(trial_convergence_cost.{json,md}).

Another hand (``--hand parallel_jaw``, its pairs made by ``trial_pairs.py --hand``): its
model at every numerics, its reference and refinement, written to
trial_convergence_<hand>.{json,md,png}.

Where the default's disagreements come from (520 pairs, "torque 1/480 s 60 it" against its
reference): 60 labels differ, and in 34 of them the default's closing ran to the 2 s cut.
Those are grasps where one finger swings past the object: at 1/960 s and 150 iterations its
velocity motor reaches the closed limit after 1.92 s and the closing ends at 1.96 s, at
1/480 s and 60 iterations the same swing takes 2.1 to 2.4 s, while the other fingers hold
the object with saturated velocity motors, which creep. The rest flip between every pair of
numerics (a grasp on the edge of holding). Tried, and not made the default (agreement on
prior / planned grasps against each model's own reference, 520 pairs unless stated):

- 3 s to close ("torque 3 s"): 86.9% / 88.5% (the default: 86.2% / 90.8%); the slow swing,
  not the cut, decides.
- A blocked finger joint presses with its constant torque during the closing too, instead of
  its saturated velocity motor: 87.7% / 93.5%, but a torque without a speed limit flicks away
  an object that gives way (a capsule rolls 25 cm), which a real drive does not: 146 of 520
  trials end with no contact, against 28.
- That torque with a speed term (a DC drive's torque-speed line, the speed term as Bullet's
  joint damping, with 0.005 kg m^2 of drive inertia): converged at 1/960 s, unstable at
  1/480 s and 1/240 s (the explicit damping throws the hand off its constraint; no success).
- A finger that the kinematic closing check finds cannot touch the object starts where its
  free swing ends: 12% fewer steps, the same agreement as the default on the first 264 pairs.

The default became 1/480 s with 150 iterations (it was 60): 91.5% / 93.5% against the
reference, which agrees 93.5% / 95.4% with its refinement. Bullet's solver residual threshold
(``solverResidualThreshold``: the iterations of a step end once every row's velocity error is
below it) makes 150 iterations cheaper, 410 ms per trial at 1e-4 and 423 ms at 1e-5 against
561 ms, but gave 90.4% / 93.1% and 89.6% / 92.7%, below the target line; its labels differ
from the plain 150 iterations' on 7.3% / 3.5% of the pairs, about the trial's micrometre noise
floor (``trial_chaos.py``). Not adopted. Fewer iterations during the lift and the hold alone
(``VARIANTS``, ``trial_variants.py``): 60 give 91.5% / 91.2% at 0.78 x the default's CPU, 100
give 91.2% / 91.9% at 0.87 x; the planned grasps fall below the line, so the hold needs the
150 iterations as much as the closing does. Not adopted.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import multiprocessing as mp
import platform
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm
from trial_pairs import load_pairs
from yardstick import yardstick_seconds

from simulators.grasping.hand.controller import ControllerConfig
from simulators.grasping.hand.hands import DEFAULT_HAND
from simulators.grasping.hand.model import HandGeometry
from simulators.grasping.hand.protocol import Hold, TrialConfig
from simulators.grasping.simulator import GraspSimulator, SimulatorConfig
from simulators.grasping.world.scene import sample_latent

RESULTS = Path(__file__).parent / "results"
CACHE = Path(__file__).parent.parent / "runs" / "trial_convergence"

#: Models of the hand: (TrialConfig fields, HandGeometry fields), numerics excluded; a
#: "controller" entry holds ControllerConfig fields. "motor": the first trial (velocity motors
#: saturated at the finger torques hold the grasp, a lift at constant speed, no drive
#: inertia); "torque": the same torques as joint forces during the lift and the hold, a
#: minimum-jerk lift; "drive": "torque" with the reflected inertia of the finger drives
#: (``HandGeometry.link_inertia``); "torque 3 s": "torque" with 3 s to close instead of 2 (a
#: finger that swings past the object takes 1.9 s to reach its limit, so the 2 s cut can land
#: just before the swing is seen to miss).
MODELS = {
    "motor": ({"grip": "motor", "lift_profile": "constant"}, {"link_inertia": 0.0}),
    "torque": ({"grip": "torque", "lift_profile": "minimum_jerk"}, {"link_inertia": 0.0}),
    "drive": ({"grip": "torque", "lift_profile": "minimum_jerk"}, {"link_inertia": 0.005}),
    "torque 3 s": ({"grip": "torque", "close_time": 3.0}, {"link_inertia": 0.0}),
}
#: Variants of the default (its model with these TrialConfig fields at its numerics), each
#: compared with the default model's reference by ``trial_variants.py``.
VARIANTS = {
    "torque hold 60 it": {"hold_iterations": 60},
    "torque hold 100 it": {"hold_iterations": 100},
}
#: Models of the other hands (``--hand``): name -> TrialConfig fields (the hand's own model
#: and dimensions, ``hand.hands``).
HAND_MODELS = {"parallel_jaw": {"jaw": {}}}
#: Success rules: TrialConfig fields applied to the measured Hold.
RULES = {"slip": {"max_speed": float("inf")}, "rest": {"max_speed": 0.002}}
#: The trial before this study and the default it chose: (model, numerics).
FORMER = ("motor", (1 / 240, 30))
DEFAULT = ("torque", (1 / 480, 150))
REFERENCE = (1 / 960, 150)
REFINEMENT = (1 / 1920, 150)
#: Numerics tried for each model: (time step, solver iterations).
NUMERICS = [
    (1 / 240, 30),
    (1 / 240, 60),
    (1 / 240, 150),
    (1 / 480, 30),
    (1 / 480, 60),
    (1 / 480, 150),
    (1 / 960, 60),
]


def candidate_name(model: str, numerics: tuple[float, int]) -> str:
    """E.g. "torque 1/240 s 30 it"."""
    return f"{model} 1/{round(1 / numerics[0])} s {numerics[1]} it"


def models_of(hand: str) -> list[str]:
    """The models studied for ``hand``."""
    return list(MODELS) if hand == DEFAULT_HAND else list(HAND_MODELS[hand])


def simulator_config(
    model: str, numerics: tuple[float, int], hand_name: str = DEFAULT_HAND
) -> SimulatorConfig:
    """The measuring configuration of a candidate (no speed limit: rules apply afterwards)."""
    dt, iterations = numerics
    if hand_name != DEFAULT_HAND:
        fields = HAND_MODELS[hand_name][model]
        trial = TrialConfig(
            time_step=dt, solver_iterations=iterations, max_speed=float("inf"), **fields
        )
        return SimulatorConfig(trial=trial, hand=hand_name)
    if model in VARIANTS:
        trial, hand = MODELS[DEFAULT[0]]
        trial = {**trial, **VARIANTS[model]}
    else:
        trial, hand = MODELS[model]
        trial = dict(trial)
    controller = ControllerConfig(**trial.pop("controller", {}))
    return SimulatorConfig(
        trial=TrialConfig(
            time_step=dt,
            solver_iterations=iterations,
            max_speed=float("inf"),
            controller=controller,
            **trial,
        ),
        hand=HandGeometry(**hand),
    )


def _hold_dict(hold: Hold | None) -> dict | None:
    return None if hold is None else dataclasses.asdict(hold)


_SIMS: dict[str, GraspSimulator] = {}


def run_task(task: tuple[str, str, tuple[float, int], bool, list[tuple[int, dict]], str]):
    """Run one candidate on a few pairs in this worker: [(pair index, record)]."""
    name, model, numerics, stress, pairs, hand = task
    if name not in _SIMS:
        _SIMS[name] = GraspSimulator("test", simulator_config(model, numerics, hand))
    sim = _SIMS[name]
    out = []
    for index, pair in pairs:
        latent = sample_latent(pair["seed"], sim.objects, sim.config.scene)
        sim.world(latent)
        h = np.asarray(pair["h"], dtype=float)
        t = time.process_time()
        outcome = sim.trial.run(h[:3], h[3:], latent.tau, park=False)
        cpu = time.process_time() - t
        record = {
            "reason": outcome.reason,
            "steps": outcome.steps,
            "cpu": cpu,
            "hold": _hold_dict(sim.trial.hold),
        }
        if stress and outcome.success:
            record["stress"] = [dataclasses.asdict(h) for h in sim.trial.stress_holds()]
        sim.trial.park()
        out.append((index, record))
    return name, out


def _cache_path(name: str) -> Path:
    return CACHE / (name.replace(" ", "_").replace("/", "-") + ".jsonl")


def load_cache(name: str) -> dict[int, dict]:
    """Cached records of a candidate, by pair index."""
    path = _cache_path(name)
    if not path.exists():
        return {}
    records = {}
    for line in path.read_text().splitlines():
        if line.strip():
            item = json.loads(line)
            records[item["index"]] = item["record"]
    return records


def run_candidates(
    candidates, pairs, workers: int, chunk: int = 4, hand: str = DEFAULT_HAND
) -> None:
    """Run every (candidate, pair) not yet cached, ``workers`` processes, appending to the
    cache as results come back."""
    CACHE.mkdir(parents=True, exist_ok=True)
    tasks = []
    for name, model, numerics, stress in candidates:
        done = load_cache(name)
        todo = [(i, p) for i, p in enumerate(pairs) if i not in done]
        for k in range(0, len(todo), chunk):
            tasks.append((name, model, numerics, stress, todo[k : k + chunk], hand))
    if not tasks:
        return
    total = sum(len(t[4]) for t in tasks)
    ctx = mp.get_context("spawn")
    with ctx.Pool(workers) as pool, tqdm(total=total, desc="trials") as bar:
        for name, records in pool.imap_unordered(run_task, tasks):
            with _cache_path(name).open("a") as f:
                for index, record in records:
                    f.write(json.dumps({"index": index, "record": record}) + "\n")
            bar.update(len(records))


def label(record: dict, rule: str) -> bool:
    """The record's label under ``rule`` (the trial's ``held`` on its measured Hold)."""
    if record["reason"] != "success":
        return False
    config = TrialConfig(**RULES[rule])
    return config.held(Hold(**record["hold"]))


def stress_ok(record: dict, rule: str) -> bool:
    """Does a success survive the stress test under ``rule`` (``TrialConfig.survives``)?"""
    return TrialConfig(**RULES[rule]).survives([Hold(**h) for h in record["stress"]])


def summarise(records: dict[int, dict], reference: dict[int, dict], pairs, rule: str) -> dict:
    """Agreement with the reference (by kind), CPU, creep and stress of one candidate."""
    common = sorted(set(records) & set(reference))
    out: dict = {"pairs": len(common)}
    for kind in ("prior", "planned"):
        idx = [i for i in common if pairs[i]["kind"] == kind]
        same = [label(records[i], rule) == label(reference[i], rule) for i in idx]
        out[f"agreement_{kind}"] = float(np.mean(same)) if same else float("nan")
        out[f"success_{kind}"] = float(np.mean([label(records[i], rule) for i in idx]))
    out["cpu_ms"] = 1e3 * float(np.mean([records[i]["cpu"] for i in common]))
    wins = [records[i] for i in common if label(records[i], rule)]
    hold_time = TrialConfig().hold_time
    out["successes"] = len(wins)
    out["creep_mm_s"] = (
        1e3 * float(np.median([r["hold"]["slip"] for r in wins])) / hold_time
        if wins
        else float("nan")
    )
    stressed = [r for r in wins if "stress" in r]
    out["stress_survival"] = (
        float(np.mean([stress_ok(r, rule) for r in stressed])) if stressed else None
    )
    out["stressed"] = len(stressed)
    return out


def candidates_for(args) -> list[tuple[str, str, tuple[float, int], bool, int]]:
    """(name, model, numerics, stress, pairs) of every candidate of the study: for each model
    its reference, the numerics of ``NUMERICS`` (the models in ``--full-models``; the others
    at 1/240 s with 30 and 150 iterations) and, for the models in ``--refine-models``, the
    refinement on ``--refinement-pairs``. "drive" runs on ``--pairs``, "motor" on
    ``--motor-pairs`` and "torque" (an ablation) on ``--ablation-pairs``. Another hand's
    models run every numerics on ``--pairs``, and their refinement."""
    sizes = {"drive": args.pairs, "motor": args.motor_pairs, "torque": args.ablation_pairs}
    sizes["torque 3 s"] = args.pairs
    other = args.hand != DEFAULT_HAND
    out = []
    for model in models_of(args.hand):
        n_pairs = args.pairs if other else sizes[model]
        full = other or model in args.full_models
        numerics = NUMERICS if full else [(1 / 240, 30), (1 / 240, 150)]
        for n in numerics:
            out.append((candidate_name(model, n), model, n, True, n_pairs))
        out.append((candidate_name(model, REFERENCE), model, REFERENCE, False, n_pairs))
        if other or model in args.refine_models:
            refine = min(args.refinement_pairs, n_pairs)
            out.append((candidate_name(model, REFINEMENT), model, REFINEMENT, False, refine))
    return out


def record_yardstick() -> float:
    """Measure the yardstick, add it to those of earlier runs of the study (the cache holds
    trials of several runs) and return the median of all: the unit of the cost ratios."""
    CACHE.mkdir(parents=True, exist_ok=True)
    path = CACHE / "yardstick.jsonl"
    with path.open("a") as f:
        f.write(json.dumps({"seconds": yardstick_seconds(), "time": time.time()}) + "\n")
    values = [json.loads(line)["seconds"] for line in path.read_text().splitlines() if line]
    return float(np.median(values))


def side_by_side(a: tuple[str, tuple], b: tuple[str, tuple], pairs, n: int) -> dict:
    """CPU ms per trial of two candidates (model, numerics) on the same first ``n`` pairs, the
    trials interleaved in one process with the yardstick measured before and after, so that
    the load of the machine weighs on both alike."""
    sims = [GraspSimulator("test", simulator_config(*c)) for c in (a, b)]
    cpu = [0.0, 0.0]
    yard = [yardstick_seconds()]
    for pair in tqdm(pairs[:n], desc="side by side"):
        h = np.asarray(pair["h"], dtype=float)
        for k, sim in enumerate(sims):
            latent = sample_latent(pair["seed"], sim.objects, sim.config.scene)
            sim.world(latent)
            t = time.process_time()
            sim.trial.run(h[:3], h[3:], latent.tau)
            cpu[k] += time.process_time() - t
    yard.append(yardstick_seconds())
    for sim in sims:
        sim.close()
    y = float(np.mean(yard))
    out = {"pairs": n, "yardstick_s": y}
    for (model, numerics), total in zip((a, b), cpu, strict=True):
        ms = 1e3 * total / n
        out[candidate_name(model, numerics)] = {"cpu_ms": ms, "cost_ratio": ms / (1e3 * y)}
    return out


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--pairs", type=int, default=520)
    p.add_argument("--refinement-pairs", type=int, default=120)
    p.add_argument("--motor-pairs", type=int, default=200)
    p.add_argument("--ablation-pairs", type=int, default=120)
    p.add_argument("--full-models", nargs="*", default=["torque", "drive"])
    p.add_argument("--refine-models", nargs="*", default=["torque", "drive"])
    p.add_argument("--workers", type=int, default=2)
    p.add_argument(
        "--hand", default=DEFAULT_HAND, help="the hand (its pairs: trial_pairs.py --hand)"
    )
    p.add_argument(
        "--only", nargs="*", default=None, help="run only candidates named with one of these"
    )
    p.add_argument("--no-run", action="store_true", help="summarise the cache only")
    p.add_argument(
        "--side-by-side", type=int, default=100, help="pairs timed for the former and the default"
    )
    p.add_argument(
        "--cost-only",
        action="store_true",
        help="only time the former trial and the default side by side (trial_convergence_cost.*)",
    )
    args = p.parse_args(argv)
    pairs = load_pairs(args.hand)
    if args.cost_only:
        return write_cost(side_by_side(FORMER, DEFAULT, pairs, args.side_by_side))
    candidates = candidates_for(args)
    record_yardstick()
    if not args.no_run:
        for n_pairs in sorted({c[-1] for c in candidates}, reverse=True):
            chosen = [c[:4] for c in candidates if c[-1] == n_pairs]
            if args.only:
                chosen = [c for c in chosen if any(o in c[0] for o in args.only)]
            run_candidates(chosen, pairs[:n_pairs], args.workers, hand=args.hand)
    yard = record_yardstick()
    result = {
        "machine": platform.processor() or platform.machine(),
        "hand": args.hand,
        "yardstick_s": yard,
        "pairs": len(pairs),
        "reference": list(REFERENCE),
        "refinement": list(REFINEMENT),
        "rules": {k: {f: str(v) for f, v in r.items()} for k, r in RULES.items()},
        "candidates": {},
    }
    for model in models_of(args.hand):
        ref = load_cache(candidate_name(model, REFERENCE))
        for name, m, numerics, _, _ in candidates:
            if m != model:
                continue
            records = load_cache(name)
            if not records or not ref:
                continue
            for rule in RULES:
                s = summarise(records, ref, pairs, rule)
                s.update(model=model, rule=rule, time_step=numerics[0], iterations=numerics[1])
                s["cost_ratio"] = s["cpu_ms"] / (1e3 * yard)
                result["candidates"][f"{name}, {rule} rule"] = s
    if args.side_by_side and args.hand == DEFAULT_HAND:
        result["side_by_side"] = side_by_side(FORMER, DEFAULT, pairs, args.side_by_side)
    RESULTS.mkdir(exist_ok=True)
    stem = _stem(args.hand)
    (RESULTS / f"{stem}.json").write_text(json.dumps(result, indent=2))
    write_table(result)
    plot(result)
    print((RESULTS / f"{stem}.md").read_text())
    return result


def write_cost(cost: dict) -> dict:
    """Write the side-by-side timing alone to trial_convergence_cost.{json,md}."""
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "trial_convergence_cost.json").write_text(json.dumps(cost, indent=2))
    rows = [
        f"| {name} | {v['cpu_ms']:.0f} | {v['cost_ratio']:.2f} |"
        for name, v in cost.items()
        if isinstance(v, dict)
    ]
    text = "\n".join([
        "# Cost of a trial, the former against the default (benchmarks/trial_convergence.py "
        "--cost-only)",
        "",
        f"{cost['pairs']} pairs, the trials interleaved in one process; yardstick "
        f"{cost['yardstick_s']:.3f} s CPU (2,000 steps of 12 boxes on a plane).",
        "",
        "| trial | CPU ms / trial | cost / yardstick |",
        "| --- | --- | --- |",
        *rows,
        "",
    ])  # fmt: skip
    (RESULTS / "trial_convergence_cost.md").write_text(text)
    print(text)
    return cost


def _stem(hand: str) -> str:
    """Name of the result files of ``hand``'s study."""
    return "trial_convergence" if hand == DEFAULT_HAND else f"trial_convergence_{hand}"


def _pct(v) -> str:
    return "-" if v is None or v != v else f"{v:.1%}"


def write_table(result: dict) -> None:
    """benchmarks/results/trial_convergence.md: one row per candidate and rule."""
    hand = result.get("hand", DEFAULT_HAND)
    lines = [
        "# Trial convergence (benchmarks/trial_convergence.py"
        + ("" if hand == DEFAULT_HAND else f" --hand {hand}")
        + ")",
        "",
        f"Reference of each model: 1/{round(1 / REFERENCE[0])} s, {REFERENCE[1]} iterations; its "
        f"row at 1/{round(1 / REFINEMENT[0])} s is its refinement (its own agreement). "
        f"Yardstick (2,000 steps of 12 boxes on a plane): {result['yardstick_s']:.3f} s CPU, the "
        "median of its measurements at the start and end of every run of the study. "
        "Rules: slip (2 cm in the 1 s hold), rest (slip, and below "
        f"{1e3 * RULES['rest']['max_speed']:.0f} mm/s in the hand over the last 0.25 s). "
        "Stress: successes still held after 2 s more and 1 g sideways x 4.",
        "",
        "| candidate | rule | pairs | agreement, prior | agreement, planned | successes "
        "| CPU ms / trial | cost / yardstick | creep of successes (mm/s) | stress survival |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, s in result["candidates"].items():
        lines.append(
            f"| {name.rsplit(',', 1)[0]} | {s['rule']} | {s['pairs']} | "
            f"{_pct(s['agreement_prior'])} | {_pct(s['agreement_planned'])} | {s['successes']} "
            f"| {s['cpu_ms']:.0f} | {s['cost_ratio']:.2f} | {s['creep_mm_s']:.2f} | "
            f"{_pct(s['stress_survival'])} |"
        )
    sbs = result.get("side_by_side")
    if sbs:
        lines += ["", f"Side by side on {sbs['pairs']} pairs in one process (yardstick "
                  f"{sbs['yardstick_s']:.3f} s): "
                  + "; ".join(f"{k}: {v['cpu_ms']:.0f} ms, {v['cost_ratio']:.2f} x yardstick"
                              for k, v in sbs.items() if isinstance(v, dict))
                  + "."]  # fmt: skip
    (RESULTS / f"{_stem(hand)}.md").write_text("\n".join(lines) + "\n")


def plot(result: dict) -> None:
    """benchmarks/results/trial_convergence.png: agreement against cost per trial."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = [
        k
        for k in ("prior", "planned")
        if any(s[f"agreement_{k}"] == s[f"agreement_{k}"] for s in result["candidates"].values())
    ]  # the kinds of grasps the pairs have (a hand without a model: prior draws only)
    fig, axes = plt.subplots(1, len(kinds), figsize=(5 * len(kinds), 4), sharey=True)
    axes = np.atleast_1d(axes)
    for ax, kind in zip(axes, kinds, strict=True):
        for name, s in result["candidates"].items():
            marker = "o" if s["model"] == "torque" else "s"
            colour = "tab:blue" if s["rule"] == "rest" else "tab:orange"
            ax.scatter(s["cost_ratio"], s[f"agreement_{kind}"], marker=marker, color=colour)
            ax.annotate(
                name.split(",")[0].replace(" it", ""), (s["cost_ratio"], s[f"agreement_{kind}"]),
                fontsize=6, xytext=(3, 2), textcoords="offset points",
            )  # fmt: skip
        ax.set_xscale("log")
        ax.set_xlabel("CPU per trial / yardstick")
        ax.set_title(f"{kind} grasps")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("label agreement with the model's reference")
    fig.suptitle("Trial convergence: squares motor grip, circles torque grip; "
                 "orange slip rule, blue rest rule", fontsize=9)  # fmt: skip
    fig.tight_layout()
    fig.savefig(RESULTS / f"{_stem(result.get('hand', DEFAULT_HAND))}.png", dpi=130)
    plt.close(fig)


if __name__ == "__main__":
    main()
