"""The sbi-grasp command end to end at toy size: generate, train, evaluate, grasp."""

import json

import pytest

from simulators.grasping.cli import main
from simulators.grasping.evaluate import EvalConfig, format_results, summarize_evaluation


def test_generate_train_evaluate_grasp(tmp_path, capsys):
    data, model, ev = tmp_path / "data", tmp_path / "model", tmp_path / "eval"
    main(
        [
            "generate",
            "--out",
            str(data),
            "--scenes",
            "3",
            "--grasps",
            "8",
            "--shard-size",
            "2",
            "--quiet",
            "--threads",
            "1",
        ]
    )
    assert json.loads((data / "dataset.json").read_text())["complete"]

    train = [
        "train",
        "--data",
        str(data),
        "--out",
        str(model),
        "--ensemble",
        "2",
        "--epochs",
        "1",
        "--batch-size",
        "8",
        "--quiet",
        "--threads",
        "1",
    ]
    main(train)
    assert (model / "model.pt").is_file() and (model / "member-1" / "model.pt").is_file()
    main(train)  # resumes: both members are loaded
    assert capsys.readouterr().out.count("loaded from") == 2
    with pytest.raises(ValueError, match="other options"):
        main(
            [
                "train",
                "--data",
                str(data),
                "--out",
                str(model),
                "--ensemble",
                "2",
                "--epochs",
                "2",
                "--quiet",
            ]
        )

    small = ["--num-init", "32", "--iters", "3", "--recomputes", "1", "--quiet", "--threads", "1"]
    main(
        [
            "evaluate",
            "--model",
            str(model),
            "--out",
            str(ev),
            "--scenes",
            "2",
            "--baseline-grasps",
            "4",
            *small,
        ]
    )
    printed = capsys.readouterr().out
    assert "MAP" in printed and "MLE" in printed and "random prior sample" in printed
    results = json.loads((ev / "results.json").read_text())
    n = results["summary"]["scenes"]
    assert n == len(results["scenes"]) == len(list((ev / "scenes").glob("*.json")))
    for record in results["scenes"]:
        for method in ("map", "mle", "best_of_prior"):
            attempts = record[method]["attempts"]
            assert 1 <= len(attempts) <= 2
            # a recompute happens only after a collision at the pre-grasp pose
            assert all(a["reason"] == "collision" for a in attempts[:-1])
            assert len(attempts[0]["h"]) == 7
    with pytest.raises(ValueError, match="another config"):
        main(
            [
                "evaluate",
                "--model",
                str(model),
                "--out",
                str(ev),
                "--scenes",
                "3",
                "--baseline-grasps",
                "4",
                *small,
            ]
        )

    png = tmp_path / "grasp.png"
    main(["grasp", "--model", str(model), "--seed", "3", "--out", str(png), *small])
    assert png.is_file() and (tmp_path / "grasp_tsdf.png").is_file()


def test_summary_table_of_records():
    record = {"random": {"success_rate": 0.25, "log_r": [0.0, 1.0], "success": [False, True]}}
    for method, reasons in (
        ("map", ["collision", "success"]),
        ("mle", ["no_contact"]),
        ("best_of_prior", ["slipped"]),
    ):
        record[method] = {
            "attempts": [{"h": [0] * 7, "reason": r} for r in reasons],
            "first": reasons[0] == "success",
            "final": reasons[-1] == "success",
        }
    summary = summarize_evaluation([record])
    assert summary["map"] == {
        "first_attempt": 0.0,
        "with_recomputes": 1.0,
        "mean_attempts": 2.0,
        "final_reasons": {"success": 1},
    }
    assert summary["auc_prior_grasps"] == 1.0
    table = format_results(summary)
    assert "100.0%" in table and "25.0%" in table
    assert format_results(summarize_evaluation([])) == "no scenes evaluated"
    assert EvalConfig().learning_rate == (0.008, 0.005) and EvalConfig().num_iter == 300
