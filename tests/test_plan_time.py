"""``benchmarks/plan_time.py``: the objective a stopped ascent forgoes is measured against the
all-steps ascent of the same scene, whichever scenes either case failed to plan."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent.parent / "benchmarks"))
from plan_time import forgone  # noqa: E402


def test_the_objective_forgone_pairs_the_cases_on_their_scenes():
    full, stopped = "map (100 steps)", "map (default: <= 100 steps, stopped)"
    times = {
        full: {"scene": [0, 2, 3], "objective": [1.0, 5.0, 2.0]},  # scene 1 failed here
        stopped: {"scene": [0, 1, 2], "objective": [1.0, 9.0, 4.5]},  # scene 3 failed here
    }
    assert forgone(times, stopped) == "5.0e-01"  # scene 2: 5.0 - 4.5; by position: 3.0 - 9.0
    assert forgone(times, full) == "-"  # the reference itself
    times[full]["scene"] = [3]
    times[full]["objective"] = [2.0]
    assert forgone(times, stopped) == "-"  # no scene in common
