"""The calibration of predicted success (model.calibration): Platt scaling recovers a known
map, keeps the ranking, and refuses what is no calibration."""

import numpy as np
import pytest

from simulators.grasping.model.calibration import (
    SuccessCalibration,
    fit_calibration,
    largest_gap,
    reliability_table,
)


def _outcomes(logits, slope, intercept, seed=0):
    rng = np.random.default_rng(seed)
    p = 1.0 / (1.0 + np.exp(-(slope * logits + intercept)))
    return (rng.random(len(logits)) < p).astype(float)


@pytest.mark.parametrize("slope, intercept", [(0.5, -0.4), (1.0, 0.0), (2.0, 0.7)])
def test_the_fit_recovers_a_known_map(slope, intercept):
    logits = np.random.default_rng(1).normal(0.0, 2.0, 20000)
    a, b = fit_calibration(logits, _outcomes(logits, slope, intercept))
    assert abs(a - slope) < 0.06 * slope and abs(b - intercept) < 0.06


def test_an_overconfident_prediction_is_pulled_in_and_the_ranking_kept():
    """Predictions of 0.9 that succeed 0.7 of the time (the planner's winner's curse): after
    the fit the bins agree within a few points, and the order of the grasps is unchanged."""
    logits = np.random.default_rng(2).normal(1.5, 1.0, 50000)
    y = _outcomes(logits, 0.45, -0.1, seed=3)
    before = reliability_table(1.0 / (1.0 + np.exp(-logits)), y)
    calibration = SuccessCalibration(*fit_calibration(logits, y), len(y), 100, "val", "map", "t")
    after_p = calibration(logits)
    after = reliability_table(after_p, y)
    # bins of >= 1000 grasps, where sampling noise is below 0.016 (one standard error)
    assert largest_gap(before, min_count=1000) > 0.1
    assert largest_gap(after, min_count=1000) < 0.05
    assert (np.argsort(after_p, kind="stable") == np.argsort(logits, kind="stable")).all()


def test_separable_outcomes_give_a_finite_fit():
    logits = np.linspace(-3, 3, 50)
    a, b = fit_calibration(logits, np.ones(50))
    assert np.isfinite(a) and np.isfinite(b) and a > 0


def test_bad_input_is_refused_with_its_reason():
    with pytest.raises(ValueError, match="as many outcomes"):
        fit_calibration([0.1, 0.2], [1.0])
    with pytest.raises(ValueError, match="NaN"):
        fit_calibration([0.1, float("nan")], [1.0, 0.0])
    with pytest.raises(ValueError, match="0 or 1"):
        fit_calibration([0.1, 0.2], [1.0, 0.5])
    with pytest.raises(ValueError, match="slope > 0"):
        SuccessCalibration(-1.0, 0.0, 10, 10, "val", "map", "t")
    with pytest.raises(ValueError, match="slope > 0"):
        SuccessCalibration(float("nan"), 0.0, 10, 10, "val", "map", "t")
    good = SuccessCalibration(0.5, 0.1, 10, 10, "val", "map", "t").to_dict()
    del good["intercept"]
    with pytest.raises(ValueError, match="corrupt.*intercept"):
        SuccessCalibration.from_dict(good)


def test_reliability_bins_and_their_largest_gap():
    p = np.r_[np.full(40, 0.95), np.full(40, 0.15), np.full(5, 0.55)]
    s = np.r_[np.ones(30), np.zeros(10), np.zeros(40), np.ones(5)]
    table = reliability_table(p, s)
    assert [b["n"] for b in table] == [0, 40, 0, 0, 0, 5, 0, 0, 0, 40]
    assert table[9]["rate"] == pytest.approx(0.75) and table[1]["rate"] == 0.0
    assert largest_gap(table) == pytest.approx(0.2)  # |0.95 - 0.75|; the 5-grasp bin is left out
    assert largest_gap(table, min_count=50) is None


def test_the_formula_names_the_sign_of_the_intercept_once():
    up = SuccessCalibration(0.482, 0.981, 10, 10, "val", "map", "t")
    down = SuccessCalibration(0.5, -0.25, 10, 10, "val", "map", "t")
    assert up.formula == "sigmoid(0.482 l + 0.981)"
    assert down.formula == "sigmoid(0.500 l - 0.250)"
    assert float(down(np.array(0.5))) == pytest.approx(0.5)
