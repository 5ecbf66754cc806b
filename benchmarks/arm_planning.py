"""The UR5 cell: IK and planning time, reachability, planners compared, floating hand vs arm,
the paper's retry, and the arm's camera trajectory against the fixed ring.

For ``--scenes`` training scenes (seeds 0, 1, ...) with ``--grasps`` prior draws each:

- **IK and planning time** per grasp (``ArmCell.reachable``: pre-grasp, approach and lift;
  ``ArmCell.plan``: home -> pre-grasp against the table and V), median and 90th percentile,
  wall clock on one core (target: IK + planning <= 1 s per grasp);
- **reachable fraction** of the prior's draws, by approach direction (top-down, the four side
  directions of S, and approaches from below);
- **agreement** of the floating hand (``GraspSimulator()``) and the arm
  (``GraspSimulator(arm="ur5")``) on the same grasps: the table of (hand reason, arm reason), and
  how often a floating-hand success fails with the arm, by reason;
- **planners**: OMPL's RRT-Connect against pybullet-planning's on the same problems (home ->
  reachable pre-grasp configurations, the straight segment disabled so that both must search):
  success, time median / p90, configuration checks, waypoints;
- **retry** (the paper recomputes h at most 3 times when the planner fails): with fresh prior
  draws standing in for the MAP, the arm's success rate at the first try and with up to 3
  recomputes when the grasp is unreachable or has no path;
- **base position**: the reachable fraction for a few base positions beside the table;
- **perception**: per scene, depth images from the fixed ring (6 views) and from the arm's
  camera trajectory (``robot.views``, 6 views by forward kinematics), the same noise model,
  fused at 120^3; reconstruction error against the true object mesh: accuracy (mean distance of
  V's object surface points to the mesh) and completeness (fraction of the mesh's surface
  above 15 mm within 5 mm of V's surface points).

Scenes whose TSDF shows no object are skipped (the next seed is taken). Writes
benchmarks/results/arm_planning.json and .md; per-scene records are cached in
benchmarks/results/arm_planning.partial.json so that an interrupted run resumes.

Run: OMP_NUM_THREADS=1 .venv/bin/python benchmarks/arm_planning.py [--scenes 25] [--grasps 10]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections import Counter
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree
from tqdm import tqdm

from sbi_manifold.rotations import quaternion_to_matrix
from simulators.grasping import GraspSimulator, check_grasps
from simulators.grasping.perception.depth import add_dex_noise, render_depths
from simulators.grasping.perception.tsdf import MIN_OBJECT_HEIGHT, tsdf_from_depth
from simulators.grasping.robot.cell import ArmCell, ArmConfig
from simulators.grasping.robot.joint_paths import PathPlannerConfig, plan_path
from simulators.grasping.robot.ur5 import UR5Config

RESULTS = Path(__file__).parent / "results"
ARM_REASONS = ("unreachable", "no_path", "arm_collision")


def direction(q) -> str:
    """The approach direction's name: top, up (from below), or the side axis of S."""
    a = quaternion_to_matrix(q)[:, 2]
    if a[2] < -0.7:
        return "top-down"
    if a[2] > 0.3:
        return "from below"
    i = int(np.argmax(np.abs(a[:2])))
    return ("+" if a[i] > 0 else "-") + "xy"[i]


def surface_samples(vertices, faces, n: int, rng) -> np.ndarray:
    """n points uniform on a triangle mesh's surface, (n, 3)."""
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    pick = rng.choice(len(tri), size=n, p=area / area.sum())
    u, v = rng.uniform(size=(2, n))
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[pick]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])


def reconstruction(sim, scene, extrinsics, seed: int) -> dict:
    """Accuracy and completeness (m, fraction) of the object in V fused from ``extrinsics``."""
    cfg = sim.config
    world = sim.world(scene.latent)
    meshes = world.meshes()
    depths = render_depths(
        cfg.intrinsics, list(extrinsics), meshes=meshes, client_id=sim.client, renderer=cfg.renderer
    )
    rng = np.random.default_rng([seed, 1])
    depths = np.stack([add_dex_noise(d, rng) for d in depths])
    size = cfg.scene.workspace_size
    volume = tsdf_from_depth(
        depths,
        cfg.intrinsics,
        extrinsics,
        size=size,
        resolution=120,
        origin=(-size / 2, -size / 2, 0),
    )
    try:
        points = volume.object_points()
    except ValueError:
        return {"accuracy_mm": float("nan"), "completeness": 0.0}
    truth = surface_samples(*meshes[1], 20000, np.random.default_rng(seed))
    truth = truth[truth[:, 2] >= MIN_OBJECT_HEIGHT]
    accuracy = cKDTree(truth).query(points)[0]
    near = cKDTree(points).query(truth)[0]
    return {
        "accuracy_mm": 1e3 * float(accuracy.mean()),
        "completeness": float((near < 0.005).mean()),
    }


def scene_records(hand, arm, seed: int, grasps: int, retries: int) -> dict:
    """Everything measured on one scene."""
    scene = arm.sample_scene(seed)
    torch.manual_seed(seed)
    hs = check_grasps(arm.prior(scene).sample((grasps,)))
    floating = [o.reason for o in hand.simulate_many(hs, scene)]
    cell = arm.cell
    rows = []
    for h, f in zip(hs, floating, strict=True):
        outcome = arm.simulate(h, scene)
        r = cell.last
        rows.append(
            {
                "direction": direction(h[3:]),
                "hand": f,
                "arm": outcome.reason,
                "reachable": bool(r.reach.success),
                "ik_s": r.reach.seconds,
                "plan_s": None if r.plan is None else r.plan.seconds,
                "plan_checks": None if r.plan is None else r.plan.checks,
                "plan_reason": None if r.plan is None else r.plan.reason,
                "waypoints": None if r.plan is None or r.plan.path is None else len(r.plan.path),
                "duration_s": None if r.trajectory is None else r.trajectory.duration,
                "tracking_mm": None
                if not np.isfinite(r.tracking_error)
                else 1e3 * r.tracking_error,
                "execute_s": r.execute_seconds,
            }
        )
    # The retry protocol: a fresh prior draw whenever the arm cannot reach or plan h.
    gen = torch.Generator().manual_seed(10_000 + seed)
    prior = arm.prior(scene)
    tries = []
    for _ in range(grasps):
        reasons = []
        for _ in range(retries + 1):
            h = check_grasps(_draw(prior, gen))[0]
            reasons.append(arm.simulate(h, scene).reason)
            if reasons[-1] not in ("unreachable", "no_path"):
                break
        tries.append(reasons)
    # Planners compared on this scene's reachable pre-grasps, the straight segment disabled.
    planners = {}
    goals = [cell.reachable(h) for h in hs]
    goals = [g.q_pregrasp for g in goals if g.success]
    for backend in ("ompl", "pybullet_planning"):
        cfg = PathPlannerConfig(backend=backend, direct=False)
        res = []
        for k, g in enumerate(goals[:4]):
            p = plan_path(cell.checker, cell.arm.home, g, cfg, seed=k)
            res.append(
                {
                    "reason": p.reason,
                    "s": p.seconds,
                    "checks": p.checks,
                    "waypoints": None if p.path is None else len(p.path),
                }
            )
        planners[backend] = res
    # Perception: the fixed ring against the arm's camera trajectory.
    views = cell.camera_extrinsics()
    perception = {
        "ring": reconstruction(arm, scene, arm.extrinsics, seed),
        "arm": reconstruction(arm, scene, views, seed),
    }
    return {
        "seed": seed,
        "object": scene.latent.object_name,
        "grasps": rows,
        "retries": tries,
        "planners": planners,
        "perception": perception,
    }


BASES = [
    (-0.40, 0.0, 0.15),
    (-0.40, 0.0, 0.0),
    (-0.50, 0.0, 0.15),
    (-0.35, 0.0, 0.30),
    (-0.45, 0.0, 0.45),
    (-0.35, -0.25, 0.15),
]


def base_sweep(arm: GraspSimulator, scenes: int, draws: int) -> dict:
    """Reachable fraction of prior draws for each base position in ``BASES`` (the first is the
    default), on the first ``scenes`` scenes with an object."""
    cells = {
        b: ArmCell(
            arm.objects,
            arm.trial,
            arm.config.scene,
            arm.config.hand,
            ArmConfig(robot=UR5Config(base_position=b)),
        )
        for b in BASES
    }
    hits = dict.fromkeys(BASES, 0)
    total, seed, used = 0, 0, 0
    while used < scenes:
        try:
            scene = arm.sample_scene(seed)
        except ValueError:
            seed += 1
            continue
        torch.manual_seed(50_000 + seed)
        hs = check_grasps(arm.prior(scene).sample((draws,)))
        for b, cell in cells.items():
            cell.set_scene(scene.latent, scene.fine_volume)
            hits[b] += sum(cell.reachable(h).success for h in hs)
        total += len(hs)
        used += 1
        seed += 1
    for cell in cells.values():
        cell.close()
    return {"draws": total, "reachable": {str(list(b)): hits[b] / total for b in BASES}}


def _draw(prior, gen):
    """One prior draw from a seeded torch generator."""
    state = torch.random.get_rng_state()
    torch.manual_seed(int(torch.randint(2**31 - 1, (1,), generator=gen)))
    try:
        return prior.sample((1,))
    finally:
        torch.random.set_rng_state(state)


def _quantiles(values) -> dict:
    v = np.asarray([x for x in values if x is not None], dtype=float)
    if v.size == 0:
        return {"median": None, "p90": None, "n": 0}
    return {"median": float(np.median(v)), "p90": float(np.quantile(v, 0.9)), "n": int(v.size)}


def summarise(records: list[dict]) -> dict:
    rows = [r for rec in records for r in rec["grasps"]]
    n = len(rows)
    reach = Counter(r["direction"] for r in rows)
    reach_ok = Counter(r["direction"] for r in rows if r["reachable"])
    pair = Counter((r["hand"], r["arm"]) for r in rows)
    hand_success = [r for r in rows if r["hand"] == "success"]
    lost = Counter(r["arm"] for r in hand_success if r["arm"] != "success")
    total_ik_plan = [r["ik_s"] + (r["plan_s"] or 0.0) for r in rows]
    tries = [t for rec in records for t in rec["retries"]]
    planners = {}
    for backend in ("ompl", "pybullet_planning"):
        res = [p for rec in records for p in rec["planners"][backend]]
        planners[backend] = {
            "problems": len(res),
            "solved": sum(p["reason"] == "ok" for p in res),
            "seconds": _quantiles(p["s"] for p in res),
            "checks": _quantiles(p["checks"] for p in res),
            "waypoints": _quantiles(p["waypoints"] for p in res),
        }
    perception = {
        k: {
            "accuracy_mm": float(
                np.nanmean([rec["perception"][k]["accuracy_mm"] for rec in records])
            ),
            "completeness": float(
                np.mean([rec["perception"][k]["completeness"] for rec in records])
            ),
        }
        for k in ("ring", "arm")
    }
    got_there = [r for r in rows if r["arm"] not in ARM_REASONS]
    return {
        "grasps": n,
        "scenes": len(records),
        "ik_seconds": _quantiles(r["ik_s"] for r in rows),
        "plan_seconds": _quantiles(r["plan_s"] for r in rows),
        "ik_plus_plan_seconds": _quantiles(total_ik_plan),
        "execute_seconds": _quantiles(r["execute_s"] for r in rows if r["duration_s"]),
        "trajectory_seconds": _quantiles(r["duration_s"] for r in rows),
        "tracking_mm": _quantiles(r["tracking_mm"] for r in rows),
        "reachable_fraction": sum(r["reachable"] for r in rows) / n,
        "reachable_by_direction": {d: [reach_ok[d], reach[d]] for d in sorted(reach)},
        "hand_reasons": dict(Counter(r["hand"] for r in rows)),
        "arm_reasons": dict(Counter(r["arm"] for r in rows)),
        "pairs": {f"{a} -> {b}": c for (a, b), c in sorted(pair.items())},
        "agreement": sum(r["hand"] == r["arm"] for r in rows) / n,
        "agreement_when_arm_gets_there": (
            sum(r["hand"] == r["arm"] for r in got_there) / max(1, len(got_there))
        ),
        "hand_successes": len(hand_success),
        "hand_successes_lost_with_arm": dict(lost),
        "success_hand": len(hand_success) / n,
        "success_arm": sum(r["arm"] == "success" for r in rows) / n,
        "retry": {
            "draws": len(tries),
            "success_first_try": sum(t[0] == "success" for t in tries) / max(1, len(tries)),
            "success_with_retries": sum(t[-1] == "success" for t in tries) / max(1, len(tries)),
            "planning_failures_first_try": sum(t[0] in ("unreachable", "no_path") for t in tries)
            / max(1, len(tries)),
            "planning_failures_with_retries": sum(
                t[-1] in ("unreachable", "no_path") for t in tries
            )
            / max(1, len(tries)),
            "mean_attempts": float(np.mean([len(t) for t in tries])) if tries else 0.0,
        },
        "planners": planners,
        "perception": perception,
    }


def _fmt(q: dict, scale: float = 1.0, unit: str = "") -> str:
    if q["median"] is None:
        return "-"
    return f"{q['median'] * scale:.3g} / {q['p90'] * scale:.3g}{unit}"


def markdown(s: dict, args) -> str:
    lines = [
        "# UR5 cell (benchmarks/arm_planning.py)",
        "",
        f"{s['scenes']} scenes of the 'train' set x {args.grasps} prior draws = {s['grasps']} "
        f"grasps; wall clock on one core of a shared 2-CPU machine "
        f"({platform.processor() or 'cpu'}).",
        "",
        "| measure | median / p90 | target |",
        "|---|---|---|",
        f"| IK per grasp (pre-grasp + approach + lift) | {_fmt(s['ik_seconds'], 1e3, ' ms')} | |",
        f"| planning per grasp (home -> pre-grasp) | {_fmt(s['plan_seconds'], 1e3, ' ms')} | |",
        f"| IK + planning per grasp | {_fmt(s['ik_plus_plan_seconds'], 1e3, ' ms')} | <= 1000 ms |",
        f"| execution in physics (wall) | {_fmt(s['execute_seconds'], 1e3, ' ms')} | |",
        f"| trajectory duration (simulated) | {_fmt(s['trajectory_seconds'], 1, ' s')} | |",
        f"| tracking error at the pre-grasp | {_fmt(s['tracking_mm'], 1, ' mm')} | |",
        "",
        f"Reachable fraction of the prior's draws (IK of pre-grasp, approach and lift): "
        f"**{100 * s['reachable_fraction']:.1f}%**.",
        "",
        "| approach | reachable | draws |",
        "|---|---|---|",
    ]
    for d, (ok, n) in s["reachable_by_direction"].items():
        lines.append(f"| {d} | {100 * ok / max(1, n):.0f}% | {n} |")
    lines += [
        "",
        f"Floating hand vs arm on the same grasps: success {100 * s['success_hand']:.1f}% "
        f"(hand) vs {100 * s['success_arm']:.1f}% (arm); same reason for "
        f"{100 * s['agreement']:.1f}% of the grasps, and for "
        f"{100 * s['agreement_when_arm_gets_there']:.1f}% of those the arm brings to the "
        f"pre-grasp. Of {s['hand_successes']} floating-hand successes, lost with the arm: "
        f"{s['hand_successes_lost_with_arm'] or 'none'}.",
        "",
        "| hand -> arm | grasps |",
        "|---|---|",
    ]
    lines += [f"| {k} | {v} |" for k, v in s["pairs"].items()]
    r = s["retry"]
    lines += [
        "",
        f"Retry (fresh prior draws stand in for the MAP; at most 3 recomputes when the grasp is "
        f"unreachable or has no path; {r['draws']} planned grasps): success "
        f"{100 * r['success_first_try']:.1f}% at the first try, "
        f"{100 * r['success_with_retries']:.1f}% with retries; planning failures "
        f"{100 * r['planning_failures_first_try']:.1f}% -> "
        f"{100 * r['planning_failures_with_retries']:.1f}%; {r['mean_attempts']:.2f} attempts "
        "on average.",
        "",
        "Planners on the same problems (home -> reachable pre-grasps, straight segment disabled):",
        "",
        "| planner | solved | time median / p90 | checks median / p90 | waypoints median |",
        "|---|---|---|---|---|",
    ]
    for name, p in s["planners"].items():
        lines.append(
            f"| {name} | {p['solved']}/{p['problems']} | {_fmt(p['seconds'], 1e3, ' ms')} | "
            f"{_fmt(p['checks'])} | {p['waypoints']['median']} |"
        )
    sw = s["base_sweep"]
    lines += [
        "",
        f"Base positions (x, y, z of the UR5's base in S; reachable fraction of {sw['draws']} "
        "prior draws; the first is the default):",
        "",
        "| base | reachable |",
        "|---|---|",
        *(f"| {b} | {100 * f:.1f}% |" for b, f in sw["reachable"].items()),
    ]
    pr = s["perception"]
    lines += [
        "",
        "Reconstruction of the object in V (120^3) against the true mesh, 6 views each:",
        "",
        "| cameras | accuracy (mean distance, mm) | completeness (within 5 mm) |",
        "|---|---|---|",
        *(
            f"| {name} | {pr[k]['accuracy_mm']:.2f} | {100 * pr[k]['completeness']:.1f}% |"
            for k, name in (("ring", "fixed ring"), ("arm", "arm trajectory"))
        ),
        "",
    ]
    return "\n".join(lines)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=25)
    parser.add_argument("--grasps", type=int, default=10)
    parser.add_argument("--retries", type=int, default=3)
    parser.add_argument("--fresh", action="store_true", help="ignore the partial results")
    parser.add_argument("--sweep-scenes", type=int, default=10, help="scenes of the base sweep")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    RESULTS.mkdir(exist_ok=True)
    partial = RESULTS / "arm_planning.partial.json"
    key = {"grasps": args.grasps, "retries": args.retries}
    done = {}
    if partial.exists() and not args.fresh:
        saved = json.loads(partial.read_text())
        if saved.get("key") == key:
            done = {int(k): v for k, v in saved["records"].items()}
    t0 = time.perf_counter()
    with GraspSimulator("train") as hand, GraspSimulator("train", arm="ur5") as arm:
        progress = tqdm(total=args.scenes, desc="scenes")
        seed = 0
        while sum(r is not None for r in done.values()) < args.scenes:
            if seed not in done:
                try:
                    done[seed] = scene_records(hand, arm, seed, args.grasps, args.retries)
                except ValueError as err:  # a scene whose TSDF shows no object: skipped
                    print(f"seed {seed} skipped: {err}")
                    done[seed] = None
                partial.write_text(json.dumps({"key": key, "records": done}))
            progress.update(int(done[seed] is not None))
            seed += 1
        progress.close()
        sweep = base_sweep(arm, args.sweep_scenes, args.grasps)
    records = [r for _, r in sorted(done.items()) if r is not None][: args.scenes]
    summary = summarise(records)
    summary["base_sweep"] = sweep
    summary["wall_seconds"] = time.perf_counter() - t0
    summary["args"] = vars(args)
    (RESULTS / "arm_planning.json").write_text(json.dumps(summary, indent=2))
    (RESULTS / "arm_planning.md").write_text(markdown(summary, args))
    print(markdown(summary, args))
    return summary


if __name__ == "__main__":
    main()
