"""``benchmarks/compare_evaluations.py``: two evaluations paired on the scenes both planned,
the first run minus the second, and its table names the recomputes the runs allowed."""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent.parent / "benchmarks"))
import compare_evaluations  # noqa: E402
from compare_evaluations import compare  # noqa: E402


def _run(outcomes: dict, recomputes: int = 3) -> dict:
    """An evaluation's results: ``outcomes`` maps a scene seed to MAP's (first, final), or to
    None for a skipped scene."""
    scenes = [{"seed": s, "status": "skipped"} if o is None
              else {"seed": s, "status": "ok", "map": {"first": o[0], "final": o[1]}}
              for s, o in outcomes.items()]  # fmt: skip
    config = {"object_set": "test", "seed": 1000, "max_recomputes": recomputes, "arm": None,
              "plan": {}, "reach_aware": False, "methods": ["map"]}  # fmt: skip
    return {"config": config, "summary": {"trial_version": "t"}, "scenes": scenes}


def test_runs_pair_on_the_scenes_both_planned_first_minus_second():
    a = _run({1: (True, True), 2: (False, True), 3: None, 4: (True, True)})
    b = _run({1: (False, False), 2: (False, False), 3: (True, True), 4: None})
    row = compare(a, b)["map"]
    assert row["n"] == 2
    assert (row["first"]["a"], row["first"]["b"]) == (0.5, 0.0)
    final = row["final"]["paired"]
    assert (final["wins"], final["losses"], final["difference"]) == (2, 0, 1.0)


def test_the_table_names_the_recomputes_of_the_runs(tmp_path, monkeypatch):
    folders = []
    for name in ("a", "b"):
        folder = tmp_path / name
        folder.mkdir()
        (folder / "results.json").write_text(json.dumps(_run({1: (False, True)}, recomputes=1)))
        folders.append(str(folder))
    lines = []
    monkeypatch.setattr(compare_evaluations, "save_results", lambda n, p, text: lines.extend(text))
    monkeypatch.setattr(sys, "argv", ["compare_evaluations.py", "--runs", *folders,
                                      "--labels", "new", "old"])  # fmt: skip
    compare_evaluations.main()
    rows = [t for t in lines if t.startswith("| MAP")]
    assert [t.split(" | ")[1] for t in rows] == ["first", "<= 1 recomputes"]
