r"""Which loss ``ManifoldNRE.train`` uses by default: NRE (binary cross-entropy, the paper's)
against NRE-B (the contrastive loss, K negatives per positive) on three tasks whose posteriors
are known in closed form.

Tasks (``simulators.toy``): a direction on S^2 (concentration 10), a rotation on S^3 seen
through three noisy rotated axes (noise 0.4, ``compare_sbi.py``'s task) and a pose on
R^3 x S^3 seen through noisy marker positions. For each, 10^4 simulations train one estimator
per loss with the same network, seed and early stopping, and the metrics are those of
``compare_sbi.py``: C2ST of 1000 Riemannian-MCMC samples against exact reference samples
(5 held-out observations; 0.5 is perfect), the geodesic error of the MAP to the exact mode
(for the pose also its position and angle apart), and expected coverage at 0.5 / 0.8 / 0.95
over 1000 joint draws (500 importance-resampled draws each).

Run (about 40 minutes of CPU on one thread)::

    .venv/bin/python benchmarks/default_loss.py

writes ``benchmarks/results/default_loss.json`` and ``default_loss.md``; ``--quick`` is a small
smoke run (``default_loss_quick.*``).
"""

from __future__ import annotations

import argparse
import inspect
import json
import math
import platform
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from compare_sbi import evaluate, train_ours  # noqa: E402  (a sibling script)

from sbi_manifold.inference import ManifoldNRE  # noqa: E402
from sbi_manifold.inference.nre import NRE_B_NEGATIVES  # noqa: E402
from simulators.toy import DirectionTask, PoseTask, RotationTask  # noqa: E402

RESULTS = Path(__file__).parent / "results"
#: (loss, K): the paper's NRE and NRE-B at two numbers of negatives.
LOSSES = (("nre", 1), ("nre_b", 15), ("nre_b", 63))


def default_loss() -> tuple[str, int]:
    """``ManifoldNRE.train``'s default (loss, num_negatives)."""
    params = inspect.signature(ManifoldNRE.train).parameters
    loss, k = params["loss"].default, params["num_negatives"].default
    if k is None:  # the loss's own default
        k = NRE_B_NEGATIVES if loss == "nre_b" else 1
    return loss, k


def run(cfg: dict) -> dict:
    torch.set_num_threads(1)
    tasks = [DirectionTask(concentration=10.0), RotationTask(noise=0.4), PoseTask()]
    rows = []
    for task in tasks:
        theta, x = task.sample_joint(cfg["num_simulations"], seed=0)
        _, obs = task.sample_joint(cfg["num_obs"], seed=1)
        refs = [
            task.reference_posterior(o, cfg["num_samples"], seed=2 + i) for i, o in enumerate(obs)
        ]
        modes = [task.posterior_mode(o) for o in obs]
        pairs = task.sample_joint(cfg["coverage_pairs"], seed=3)
        for loss, k in LOSSES:
            start = time.process_time()
            post = train_ours(task, theta, x, loss, 1, cfg, num_negatives=k)
            train_cpu = time.process_time() - start
            row = evaluate(task, f"{loss.upper().replace('_', '-')} (K={k})", "ours", post, obs,
                           refs, modes, pairs, cfg)  # fmt: skip
            if hasattr(task.manifold, "dist_factors"):
                gaps = [task.manifold.dist_factors(post.map(o, seed=i), modes[i])
                        for i, o in enumerate(obs)]  # fmt: skip
                row["map_position_m"] = sum(float(g[0]) for g in gaps) / len(gaps)
                row["map_angle_deg"] = sum(math.degrees(float(g[1])) for g in gaps) / len(gaps)
            rows.append({**row, "loss": loss, "num_negatives": k, "train_cpu_s": train_cpu})
            print(json.dumps(rows[-1]), flush=True)
            RESULTS.mkdir(parents=True, exist_ok=True)
            (RESULTS / f"{cfg['stem']}.partial.json").write_text(json.dumps(rows, indent=2))
    return {"config": cfg, "rows": rows, "default": default_loss(),
            "machine": f"{platform.processor() or platform.machine()}, torch {torch.__version__}, "
                       "1 thread"}  # fmt: skip


def to_markdown(result: dict, command: str) -> str:
    cfg, (loss, k) = result["config"], result["default"]
    lines = [
        "# The default loss of ManifoldNRE.train: NRE against NRE-B",
        "",
        f"Command: `{command}` ({result['machine']}). {cfg['num_simulations']} simulations per "
        f"task; C2ST and MAP over {cfg['num_obs']} observations ({cfg['num_samples']} samples), "
        f"coverage over {cfg['coverage_pairs']} pairs. The default is now loss={loss!r}, "
        f"num_negatives={k}.",
        "",
        "| task | loss | C2ST | MAP err (deg or rad) | cov 0.5 | cov 0.8 | cov 0.95 | "
        "max coverage gap | train CPU (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in result["rows"]:
        c = r["coverage"]
        gap = max(abs(c[v] - float(v)) for v in ("0.5", "0.8", "0.95"))
        if "map_angle_deg" in r:
            err = f"{r['map_position_m']:.3f} m, {r['map_angle_deg']:.1f} deg"
        else:
            err = f"{math.degrees(r['map_error_rad']):.1f} deg"
        lines.append(
            f"| {r['task']} | {r['method']} | {r['c2st']:.3f} | {err} | {c['0.5']:.3f} | "
            f"{c['0.8']:.3f} | {c['0.95']:.3f} | {gap:.3f} | {r['train_cpu_s']:.0f} |"
        )
    se = result["rows"][0]["coverage_stderr"]
    lines += ["", f"Coverage standard errors: {' / '.join(f'{s:.3f}' for s in se)}."]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a small smoke run")
    args = parser.parse_args()
    cfg = dict(num_simulations=10_000, num_obs=5, num_samples=1000, coverage_pairs=1000,
               coverage_samples=500, max_steps=10_000, stem="default_loss")  # fmt: skip
    if args.quick:
        cfg = dict(num_simulations=1000, num_obs=2, num_samples=300, coverage_pairs=30,
                   coverage_samples=100, max_steps=300, stem="default_loss_quick")  # fmt: skip
    result = run(cfg)
    command = "python benchmarks/default_loss.py" + (" --quick" if args.quick else "")
    (RESULTS / f"{cfg['stem']}.json").write_text(json.dumps(result, indent=2))
    (RESULTS / f"{cfg['stem']}.md").write_text(to_markdown(result, command))
    (RESULTS / f"{cfg['stem']}.partial.json").unlink(missing_ok=True)
    print(to_markdown(result, command))


if __name__ == "__main__":
    main()
