r"""Calibrating a model's predicted success on held-out scenes (``sbi-grasp calibrate``).

The planner plans one grasp per scene of a held-out object set (the ``val`` objects by
default: neither trained on nor evaluated on), the simulator executes it, and the map
:math:`\sigma(\alpha \ell + \beta)` of the uncalibrated logits :math:`\ell` of those grasps is
fitted to their outcomes (``model.calibration``). The scenes, the planning and the recomputes
are those of an evaluation (``evaluate.evaluate_planner`` with the one method, no extra prior
draws): its per-scene records are resumed, and the grasps fitted on are the first attempts,
which is what a planner's user is told the probability of.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from simulators.grasping.evaluate import EvalConfig, evaluate_planner
from simulators.grasping.hand.version import trial_version
from simulators.grasping.model.calibration import (
    SuccessCalibration,
    fit_calibration,
    largest_gap,
    reliability_table,
)
from simulators.grasping.planning import GraspPlanner

__all__ = ["calibrate_planner", "describe"]


def calibrate_planner(
    planner: GraspPlanner,
    config: EvalConfig,
    out: str | Path,
    model_id: str,
    show_progress: bool = True,
) -> tuple[SuccessCalibration, dict]:
    """Fit the calibration of ``planner``'s predicted success on the scenes of ``config``.

    Args:
        planner: the planner (its own calibration, if any, is ignored: the fit is on the
            uncalibrated logits).
        config: the scenes and the planning; exactly one method of ``config.methods`` (a
            planning method, not the random or geometric baselines).
        out: folder of the per-scene records (resumed).
        model_id: identifies the model in the records.

    Returns:
        (the calibration, a report: the reliability tables of the fitted grasps before and
        after, and their largest gap over bins with >= 30 grasps).

    Raises:
        ValueError: not one planning method, or fewer than 2 planned grasps were executed.
    """
    if len(config.methods) != 1 or config.methods[0] not in ("map", "mle", "best_of_prior"):
        raise ValueError(
            f"calibrate one planning method (map, mle or best_of_prior), got {config.methods}"
        )
    method = config.methods[0]
    raw = GraspPlanner(planner.estimator, planner.network_config, planner.config, planner.base_rate)
    result = evaluate_planner(
        raw,
        replace(config, calibration_grasps=0),
        out=out,
        model_id=model_id,
        show_progress=show_progress,
    )
    done = [r for r in result["scenes"] if r.get("status") == "ok" and method in r]
    first = [r[method]["attempts"][0] for r in done]
    if len(first) < 2:
        raise ValueError(f"only {len(first)} planned grasps were executed: too few to calibrate")
    p = np.clip([a["p_success"] for a in first], 1e-6, 1 - 1e-6)
    logits = np.log(p / (1 - p))
    success = np.array([a["reason"] == "success" for a in first], dtype=float)
    slope, intercept = fit_calibration(logits, success)
    calibration = SuccessCalibration(
        slope=slope,
        intercept=intercept,
        grasps=len(first),
        scenes=len(done),
        object_set=config.object_set,
        method=method,
        trial_version=trial_version(hand=planner.network_config.hand),
    )
    calibrated = calibration(logits)
    before = reliability_table(p, success)
    after = reliability_table(calibrated, success)
    report = {
        "grasps": len(first),
        "success_rate": float(success.mean()),
        "mean_predicted_before": float(p.mean()),
        "mean_predicted_after": float(calibrated.mean()),
        "largest_gap_before": largest_gap(before),
        "largest_gap_after": largest_gap(after),
        "reliability_before": before,
        "reliability_after": after,
    }
    return calibration, report


def describe(calibration: SuccessCalibration, report: dict) -> str:
    """One paragraph for the terminal."""

    def gap(v) -> str:
        return "no bin with 30 grasps" if v is None else f"{v:.3f}"

    return (
        f"calibration p = {calibration.formula} "
        f"from {calibration.grasps} {calibration.method} grasps on {calibration.scenes} "
        f"{calibration.object_set} scenes (trial {calibration.trial_version}): realised "
        f"success {report['success_rate']:.1%}, mean prediction "
        f"{report['mean_predicted_before']:.1%} before, "
        f"{report['mean_predicted_after']:.1%} after; largest bin gap "
        f"{gap(report['largest_gap_before'])} before, {gap(report['largest_gap_after'])} after"
    )
