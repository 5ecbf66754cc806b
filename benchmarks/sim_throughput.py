"""Grasp simulator throughput and label quality, for the default (feasible) and the paper's prior.

For ``--scenes`` training scenes (seeds 0, 1, ...), measures:

All times are CPU time of this process (the machine is shared, so wall clock overstates them).

- scene cost: ``sample_scene`` (latent + world + 6 depth images 640 x 480 + dex noise + TSDF
  N = 40 + box and pose), seconds per scene (target <= 0.3 s);
- the prior: acceptance rate of the feasible prior's rejection sampler (the share of the
  paper's draws that V does not rule out) and the time to draw 1000 feasible grasps for one V
  (target <= 50 ms);
- trials per second per core of ``simulate_many`` over ``--grasps`` draws of each prior (CPU
  time of this process; target >= 20 over the default prior), the outcome mix, the base
  success rate (target >= 30%, collisions <= 5%) and the CPU cost of each outcome kind;
- label noise: how often an outcome flips when h moves by 1 mm (position, random direction)
  or by 1 degree (orientation, random axis), over draws of the default prior;
- the hold test: of the successes, the share that still meets the trial's own success rule
  (``TrialConfig.held``) after a further 2 s of hold and after 0.5 s of 1 g sideways in each
  of four horizontal directions (``GraspTrial.stress``);
- the cost of a trial as a ratio to the yardstick (``yardstick.py``: 2,000 steps of 12 boxes
  settling on a plane), measured in the same run.

Writes benchmarks/results/sim_throughput.json and .md (``--former-trial``:
sim_throughput_former.*, the trial before the converged one, for the same figures side by side).

Run: .venv/bin/python benchmarks/sim_throughput.py [--scenes 10] [--grasps 30] [--former-trial]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections import Counter, defaultdict
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from yardstick import yardstick_seconds

from simulators.grasping import REASONS, GraspSimulator, check_grasps
from simulators.grasping.hand.version import trial_version
from simulators.grasping.simulator import SimulatorConfig

RESULTS = Path(__file__).parent / "results"


def _perturb(h: np.ndarray, rng: np.random.Generator, mm: float, degrees: float) -> np.ndarray:
    """h moved by ``mm`` millimetres in a random direction and turned by ``degrees`` about a
    random axis (the turn applied in the world frame)."""
    out = h.copy()
    d = rng.normal(size=3)
    out[:3] += mm * 1e-3 * d / np.linalg.norm(d)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    half = np.deg2rad(degrees) / 2
    w1, (x1, y1, z1) = np.cos(half), np.sin(half) * axis
    w2, x2, y2, z2 = h[3:]
    out[3:] = [
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ]
    return out


def _stress(sim: GraspSimulator, scene, h: np.ndarray) -> bool:
    """Run the grasp; a success must then still meet the trial's own success rule after 2 s
    more hold and after 0.5 s of 1 g sideways in each of 4 directions
    (``GraspTrial.stress``)."""
    trial = sim.trial
    sim.world(scene.latent)
    h = check_grasps(h)[0]
    held = trial.run(h[:3], h[3:], scene.latent.tau, park=False).success and trial.stress()
    trial.park()
    return held


def _trials(sim, scenes, hs_by_scene):
    """Outcomes and CPU seconds per trial."""
    outcomes, cpu = [], []
    for scene, hs in zip(scenes, hs_by_scene, strict=True):
        sim.world(scene.latent)
        for h in hs:
            t = time.process_time()
            outcomes.append(sim.simulate(h, scene))
            cpu.append(time.process_time() - t)
    return outcomes, np.array(cpu)


def _summary(outcomes, cpu) -> dict:
    reasons = [o.reason for o in outcomes]
    counts = Counter(reasons)
    n = len(reasons)
    cost = defaultdict(list)
    for r, t in zip(reasons, cpu, strict=True):
        cost[r].append(t)
    return {
        "trials": n,
        "trials_per_s_per_core": n / float(cpu.sum()),
        "success_rate": counts["success"] / n,
        "mix": {r: counts[r] / n for r in REASONS if counts[r]},
        "ms_per_outcome": {r: 1e3 * float(np.mean(v)) for r, v in cost.items()},
    }


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--scenes", type=int, default=10)
    p.add_argument("--grasps", type=int, default=30)
    p.add_argument("--noise-grasps", type=int, default=60)
    p.add_argument("--stress", type=int, default=40, help="successes put to the stress test")
    p.add_argument(
        "--former-trial",
        action="store_true",
        help="the trial before the converged one (1/240 s, 30 iterations, velocity motors hold "
        "the grip, a lift at constant speed), to compare; writes sim_throughput_former.*",
    )
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    yard = [yardstick_seconds()]
    config = SimulatorConfig()
    if args.former_trial:
        config = SimulatorConfig(
            trial=replace(
                config.trial,
                time_step=1 / 240,
                solver_iterations=30,
                grip="motor",
                lift_profile="constant",
            ),
            hand=replace(config.hand, link_inertia=0.0),
        )
    name = "sim_throughput_former" if args.former_trial else "sim_throughput"
    sim = GraspSimulator("train", config)
    scenes, scene_s = [], []
    seed = 0
    while len(scenes) < args.scenes:
        t = time.process_time()
        try:
            scenes.append(sim.sample_scene(seed))
            scene_s.append(time.process_time() - t)
        except ValueError:
            pass
        seed += 1

    # The prior: acceptance and the time to draw 1000 feasible grasps for one V.
    accept, draw_ms, feasible_hs, paper_hs = [], [], [], []
    for k, scene in enumerate(scenes):
        prior = sim.prior(scene)
        torch.manual_seed(k)
        prior.sample((10,))  # warm the caches (hand boxes, points)
        t = time.process_time()
        try:
            prior.sample((1000,))
            draw_ms.append(1e3 * (time.process_time() - t))
        except ValueError:
            draw_ms.append(float("nan"))
        accept.append(float(prior.log_normalizer.exp()))
        torch.manual_seed(100 + k)
        feasible_hs.append(check_grasps(prior.sample((args.grasps,)).double().numpy()))
        paper_hs.append(check_grasps(prior.base.sample((args.grasps,)).double().numpy()))

    feasible, feasible_cpu = _trials(sim, scenes, feasible_hs)
    paper, paper_cpu = _trials(sim, scenes, paper_hs)

    # Label noise around draws of the default prior.
    rng = np.random.default_rng(0)
    flips = {"1 mm": [], "1 degree": []}
    pool = [(s, h) for s, hs in zip(scenes, feasible_hs, strict=True) for h in hs]
    picks = rng.choice(len(pool), size=min(args.noise_grasps, len(pool)), replace=False)
    for i in picks:
        scene, h = pool[i]
        base = sim.simulate(h, scene).success
        flips["1 mm"].append(sim.simulate(_perturb(h, rng, 1.0, 0.0), scene).success != base)
        flips["1 degree"].append(sim.simulate(_perturb(h, rng, 0.0, 1.0), scene).success != base)

    # The hold test against a stricter one.
    successes = [
        (s, h)
        for (s, hs), outs in zip(
            zip(scenes, feasible_hs, strict=True),
            np.array_split(np.array(feasible, dtype=object), len(scenes)),
            strict=True,
        )
        for h, o in zip(hs, outs, strict=True)
        if o.success
    ][: args.stress]
    survived = [_stress(sim, s, h) for s, h in successes]
    sim.close()
    yard.append(yardstick_seconds())
    yardstick = float(np.mean(yard))
    trial_ms = 1e3 * float(np.mean(feasible_cpu))

    result = {
        "config": vars(args),
        "machine": f"{platform.processor() or platform.machine()}, torch threads 1",
        "scene_seconds": float(np.mean(scene_s)),
        "prior_acceptance": float(np.mean(accept)),
        "prior_acceptance_per_scene": accept,
        "ms_per_1000_feasible_draws_median": float(np.nanmedian(draw_ms)),
        "ms_per_1000_feasible_draws_max": float(np.nanmax(draw_ms)),
        "feasible_prior": _summary(feasible, feasible_cpu),
        "paper_prior": _summary(paper, paper_cpu),
        "label_flip_rate": {k: float(np.mean(v)) for k, v in flips.items()},
        "label_noise_grasps": len(picks),
        "stress_test": {"successes": len(successes), "still_held": int(sum(survived))},
        "yardstick_s": yardstick,
        "trial_ms": trial_ms,
        "cost_ratio": trial_ms / (1e3 * yardstick),
        "trial_version": trial_version(sim.config.trial, sim.config.hand),
    }
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{name}.json").write_text(json.dumps(result, indent=2))
    f, pp = result["feasible_prior"], result["paper_prior"]

    def mix(s):
        return ", ".join(f"{r} {v:.0%}" for r, v in s["mix"].items())

    def cost(s):
        return ", ".join(f"{r} {v:.0f}" for r, v in s["ms_per_outcome"].items())

    lines = [
        "# Grasp simulator throughput (benchmarks/sim_throughput.py)",
        "",
        f"{args.scenes} train scenes x {args.grasps} grasps per prior; one core "
        f"({result['machine']}); CPU time of the process; trial {result['trial_version']}.",
        "",
        "| quantity | value | target |",
        "| --- | --- | --- |",
        f"| scene + depth + TSDF (CPU) | {result['scene_seconds']:.2f} s | <= 0.3 s |",
        f"| feasible prior: acceptance of the paper's draws | {result['prior_acceptance']:.1%} "
        "| reported |",
        f"| 1000 feasible draws for one V, CPU (median / max) | "
        f"{result['ms_per_1000_feasible_draws_median']:.0f} / "
        f"{result['ms_per_1000_feasible_draws_max']:.0f} ms | <= 50 ms |",
        f"| trials / s / core, default prior | {f['trials_per_s_per_core']:.1f} | >= 20 |",
        f"| base success rate, default prior | {f['success_rate']:.1%} | >= 30% |",
        f"| collisions, default prior | {f['mix'].get('collision', 0.0):.1%} | <= 5% |",
        f"| trials / s / core, paper prior | {pp['trials_per_s_per_core']:.1f} | |",
        f"| base success rate, paper prior | {pp['success_rate']:.1%} | |",
        f"| label flips at 1 mm / 1 degree ({len(picks)} grasps) | "
        f"{result['label_flip_rate']['1 mm']:.1%} / {result['label_flip_rate']['1 degree']:.1%}"
        " | reported |",
        f"| CPU per trial (default prior) / yardstick ({yardstick:.3f} s) | "
        f"{trial_ms:.0f} ms / {result['cost_ratio']:.3f} | reported |",
        f"| successes meeting the success rule after 2 s more + 1 g sideways x 4 | "
        f"{result['stress_test']['still_held']} / {result['stress_test']['successes']} "
        "| reported |",
        "",
        f"Outcome mix, default prior: {mix(f)}.  ",
        f"Outcome mix, paper prior: {mix(pp)}.  ",
        f"CPU ms per outcome, default prior: {cost(f)}.  ",
        f"CPU ms per outcome, paper prior: {cost(pp)}.",
        "",
    ]
    (RESULTS / f"{name}.md").write_text("\n".join(lines))
    print("\n".join(lines))
    return result


if __name__ == "__main__":
    main()
