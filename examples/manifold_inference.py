r"""Amortised inference of a direction and of a rotation, end to end.

Two problems whose parameters live on manifolds, both with exact posteriors to check against:

1. a direction :math:`\theta \in S^2` (uniform prior) observed once through power-spherical noise,
   :math:`x \sim \mathrm{PS}(\theta, 10)`; the exact posterior is :math:`\mathrm{PS}(x, 10)`;
2. a rotation, a unit quaternion :math:`q` (uniform prior, :math:`q \equiv -q`), observed through
   two rotated reference vectors with Gaussian noise; the exact posterior is a Bingham law.

For each: simulate from the joint, train a neural ratio estimator
:math:`\hat r(\theta, x) \approx p(x \mid \theta) / p(x)` (a classifier of joint pairs against
shuffled pairs), build the posterior :math:`\hat r(\theta, x)\, p(\theta)`, compute its MAP by
Riemannian gradient ascent, draw samples with MCMC on the manifold, and check calibration with
the expected coverage of highest-posterior-density regions. A figure is saved at the end.

Run: ``python examples/manifold_inference.py`` (about a minute on two cores).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch
from matplotlib.figure import Figure

from sbi_manifold.diagnostics import c2st, expected_coverage
from sbi_manifold.inference import ManifoldNRE
from sbi_manifold.plots import coverage_plot, rotation_scatter, sphere_scatter
from simulators.toy import DirectionTask, RotationTask


def infer(task, num_simulations: int, max_steps: int, seed: int) -> dict:
    """Simulate, train, and evaluate one task; returns what the figure needs."""
    print(f"\n== {task.name}: parameters on {task.manifold!r}")
    theta, x = task.sample_joint(num_simulations, seed=seed)
    start = time.perf_counter()
    trainer = ManifoldNRE(task.prior, task.manifold)
    trainer.append_simulations(theta, x).train(max_steps=max_steps, seed=seed)
    posterior = trainer.build_posterior()
    print(f"trained on {num_simulations} simulations in {time.perf_counter() - start:.1f} s")

    # One new observation with a known true parameter.
    theta_o, x_o = task.sample_joint(1, seed=seed + 1)
    theta_o, x_o = theta_o[0], x_o[0]
    estimate = posterior.map(x_o, num_init_samples=1000, num_iter=300, seed=seed)
    mode = task.posterior_mode(x_o)
    dist = task.manifold.dist
    print(f"true parameter        {[round(v, 3) for v in theta_o.tolist()]}")
    print(f"MAP                   {[round(v, 3) for v in estimate.tolist()]}")
    print(
        f"MAP to exact mode     {float(dist(estimate, mode)):.3f} rad;  "
        f"MAP to truth {float(dist(estimate, theta_o)):.3f} rad"
    )

    samples, info = posterior.sample((1000,), x_o, method="mcmc", seed=seed, return_info=True)
    reference = task.reference_posterior(x_o, 1000, seed=seed)
    print(f"MCMC: {info.summary()}")
    print(
        f"C2ST against the exact posterior: {c2st(samples, reference, task.manifold):.3f} "
        "(0.5 = indistinguishable)"
    )

    pairs = task.sample_joint(150, seed=seed + 2)
    coverage = expected_coverage(
        posterior, pairs, levels=(0.25, 0.5, 0.75, 0.9, 0.95), num_samples=300
    )
    for level, cov in zip(coverage.levels.tolist(), coverage.coverage.tolist(), strict=True):
        print(f"coverage of the {level:.2f} HPD region: {cov:.3f}")
    return dict(
        samples=samples, reference=reference, truth=theta_o, estimate=estimate, coverage=coverage
    )


def main() -> None:
    parser = argparse.ArgumentParser(description="Inference of a direction and a rotation.")
    parser.add_argument("--num-simulations", type=int, default=5000)
    parser.add_argument("--max-steps", type=int, default=2000, help="training steps per task")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("runs/manifold_inference.png"))
    args = parser.parse_args()
    # Small networks: one thread is fastest, and it never fights other processes for cores.
    torch.set_num_threads(1)

    direction = infer(
        DirectionTask(concentration=10.0), args.num_simulations, args.max_steps, args.seed
    )
    rotation = infer(RotationTask(noise=0.4), args.num_simulations, args.max_steps, args.seed)

    fig = Figure(figsize=(13, 3.6))
    ax1 = fig.add_subplot(1, 3, 1, projection="mollweide")
    sphere_scatter(
        direction["samples"],
        reference=direction["reference"],
        truth=direction["truth"],
        estimate=direction["estimate"],
        ax=ax1,
        title="direction: posterior samples (blue), exact (grey)",
    )
    ax2 = fig.add_subplot(1, 3, 2, projection="mollweide")
    rotation_scatter(
        rotation["samples"],
        truth=rotation["truth"],
        estimate=rotation["estimate"],
        ax=ax2,
        title="rotation: R e_x, R e_y, R e_z of the samples",
    )
    ax3 = fig.add_subplot(1, 3, 3)
    coverage_plot(
        [direction["coverage"], rotation["coverage"]], labels=["direction", "rotation"], ax=ax3
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110, bbox_inches="tight")
    print(f"\nfigure saved to {args.out}")


if __name__ == "__main__":
    main()
