"""``benchmarks/data_scaling.py`` refuses a trained model it would not score, before it reads
any data."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent.parent / "benchmarks"))
import data_scaling  # noqa: E402


def test_a_trained_size_outside_the_sizes_is_refused(tmp_path, monkeypatch):
    model = tmp_path / "model"
    model.mkdir()
    (model / "train.json").write_text("{}")
    argv = ["data_scaling.py", "--data", str(tmp_path / "no-data"), "--sizes", "5", "--first",
            "10", "--trained", f"7={model}"]  # fmt: skip
    monkeypatch.setattr(sys, "argv", argv)
    with pytest.raises(SystemExit, match=r"--trained names N = \[7\], which --sizes does not"):
        data_scaling.main()
    monkeypatch.setattr(sys, "argv", [*argv[:-1], f"7={tmp_path / 'none'}"])
    with pytest.raises(SystemExit, match="--trained takes N=FOLDER of a trained model"):
        data_scaling.main()
