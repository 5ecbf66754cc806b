"""The examples refuse out-of-range options by name, before any work (they run in full only
as ``make demo`` and ``make demo-manifold``)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).parent.parent / "examples"


@pytest.mark.parametrize(
    "option, value, low",
    [("--threads", "0", 1), ("--pictures", "-1", 0), ("--train-scenes", "0", 1)],
)  # fmt: skip
def test_the_grasping_example_refuses_options_out_of_range(tmp_path, option, value, low):
    run = subprocess.run(
        [sys.executable, str(EXAMPLES / "grasping.py"), "--out", str(tmp_path / "demo"),
         option, value],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert run.returncode == 2
    assert f"{option} must be >= {low}, got {value}" in run.stderr
    assert not (tmp_path / "demo").exists()  # nothing was written
