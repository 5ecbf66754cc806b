"""The sbi-grasp command end to end at toy size: generate, train, evaluate, card, grasp (from a
simulated scene and from depth images on disk)."""

import json
import shutil

import numpy as np
import pytest

from simulators.grasping import GraspPlanner, planning
from simulators.grasping.cli import main
from simulators.grasping.data.provenance import code_version
from simulators.grasping.model.files import load_model, pretrained_model_path
from simulators.grasping.perception.folder import (
    read_depth_folder,
    tsdf_from_folder,
    write_depth_folder,
)
from simulators.grasping.plan_config import PlanConfig
from simulators.grasping.results import (
    format_reliability,
    format_results,
    paired_difference,
    summarize_evaluation,
    wilson_interval,
)
from simulators.grasping.simulator import GraspSimulator

SMALL_PLAN = ["--num-init", "32", "--iters", "3", "--recomputes", "1", "--quiet"]


def _fails(args, capsys) -> str:
    """Run ``sbi-grasp args``, which must fail on a user's error: exit status 2 and one line on
    stderr, no traceback. Returns that line."""
    capsys.readouterr()
    with pytest.raises(SystemExit) as stop:
        main(args)
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.count("\n") == 1, err
    return err


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    data, model = root / "data", root / "model"
    main(["generate", "--out", str(data), "--scenes", "3", "--grasps", "8", "--shard-size", "2",
          "--quiet", "--workers", "1"])  # fmt: skip
    train = ["train", "--data", str(data), "--out", str(model), "--ensemble", "2", "--epochs",
             "1", "--scenes-per-batch", "2", "--quiet"]  # fmt: skip
    main(train)
    return root, data, model, train


def test_train_resumes_and_refuses_other_options(trained, capsys):
    root, data, model, train = trained
    assert (model / "model.pt").is_file() and (model / "member-1" / "checkpoint.pt").is_file()
    capsys.readouterr()
    main(train)  # resumes: both members are loaded
    assert capsys.readouterr().out.count("loaded from") == 2
    other = ["train", "--data", str(data), "--out", str(model), "--epochs", "2", "--quiet"]
    assert "other options" in _fails(other, capsys)
    assert "other options" in _fails([*train, "--scenes", "2"], capsys)  # other data
    assert "other options" in _fails([*train, "--outcome-input"], capsys)  # another network
    assert "other options" in _fails([*train, "--stop-on", "auc"], capsys)  # another stopping
    with pytest.raises(ValueError, match="other options"):  # --debug: the exception itself
        main([*train, "--outcome-input", "--debug"])
    prefix = root / "model-2"
    main(["train", "--data", str(data), "--out", str(prefix), "--ensemble", "1", "--epochs", "1",
          "--scenes-per-batch", "2", "--scenes", "2", "--outcome-input", "--hand-view", "3", "2",
          "4", "--quiet"])  # fmt: skip
    record = json.loads((prefix / "train.json").read_text())
    assert record["data_scenes"] == 2 and record["network"]["outcome_input"] is True
    assert record["network"]["hand_view"] == [3, 2, 4]
    assert record["options"]["stop_on"] == "loss" and record["options"]["seed"] == 0
    assert len(load_model(prefix)[0].estimators[0].lattice) == 3 * 2 * 4
    assert "other options" in _fails([*train, "--hand-view", "3", "2", "4"], capsys)
    plain = root / "model-3"  # --hand-view 0: a network without a hand view
    main(["train", "--data", str(data), "--out", str(plain), "--ensemble", "1", "--epochs", "1",
          "--scenes-per-batch", "2", "--hand-view", "0", "--quiet"])  # fmt: skip
    assert json.loads((plain / "train.json").read_text())["network"]["hand_view"] is None
    assert len(load_model(plain)[0].estimators[0].lattice) == 0


def test_train_rebuilds_missing_volumes_with_workers_and_the_same_weights(
    trained, tmp_path, capsys, monkeypatch
):
    import shutil

    import torch

    from simulators.grasping.data import dataset

    calls, rebuild = [], dataset.rebuild_volumes

    def recorded(root, config, shards, workers=1, show_progress=True):
        calls.append((list(shards), workers))
        rebuild(root, config, shards, workers, show_progress)

    monkeypatch.setattr(dataset, "rebuild_volumes", recorded)
    _, data, model, train = trained
    copy = tmp_path / "data"
    shutil.copytree(data, copy, ignore=shutil.ignore_patterns("volumes"))
    assert not (copy / "volumes").exists()
    out = tmp_path / "m"
    args = [*train[:2], str(copy), "--out", str(out), *train[5:], "--members", "0"]
    assert "workers must be >= 1" in _fails([*args, "--workers", "0"], capsys)
    main([*args, "--workers", "2"])
    assert calls == [([0, 1], 2)]  # both shards, in a pool of two processes
    rebuilt = sorted(p.name for p in (copy / "volumes").iterdir())
    assert rebuilt == sorted(p.name for p in (data / "volumes").iterdir()) and len(rebuilt) == 2
    for name in rebuilt:  # two processes remade the cache byte for byte
        assert (copy / "volumes" / name).read_bytes() == (data / "volumes" / name).read_bytes()
    ours = load_model(out / "member-0")[0].state_dict()
    theirs = load_model(model / "member-0")[0].state_dict()
    assert ours.keys() == theirs.keys()
    assert all(torch.equal(ours[k], theirs[k]) for k in ours)


def test_evaluate_resumes_and_writes_the_report_and_card(trained, capsys):
    root, _, model, _ = trained
    ev = root / "eval"
    args = ["evaluate", "--model", str(model), "--out", str(ev), "--scenes", "2",
            "--calibration-grasps", "3", *SMALL_PLAN]  # fmt: skip
    main(args)
    printed = capsys.readouterr().out
    assert "MAP" in printed and "geometric baseline" in printed and "random prior draw" in printed
    assert "(CPU " in printed
    assert "success, <= 1 recomputes (95% CI)" in printed  # the evaluation's --recomputes
    assert "<= 1 recomputes" in (ev / "grasp_evaluation.md").read_text()
    results = json.loads((ev / "test" / "results.json").read_text())
    records = [r for r in results["scenes"] if r["status"] == "ok"]
    assert len(results["scenes"]) == 2 == len(list((ev / "test" / "scenes").glob("*.json")))
    for record in records:
        for method in ("map", "mle", "best_of_prior", "prior"):
            attempts = record[method]["attempts"]
            assert 1 <= len(attempts) <= 2 and len(attempts[0]["h"]) == 7
            assert all(a["reason"] == "collision" for a in attempts[:-1])
            assert 0.0 <= attempts[0]["p_success"] <= 1.0
            assert 0.0 < attempts[0]["cpu_seconds"]  # the planning's own CPU time
        assert len(record["geometric"]["attempts"]) == 1
        assert len(record["calibration"]["success"]) == 3
    report = json.loads((ev / "grasp_evaluation.json").read_text())
    assert set(report) == {"test"} and (ev / "grasp_evaluation_reliability.png").is_file()
    main(args)  # resumed from the per-scene records: the same summary
    again = json.loads((ev / "test" / "results.json").read_text())
    assert again["summary"] == results["summary"]
    meta = ev / "test" / "eval_config.json"  # written before a field was added: still resumed
    stored = json.loads(meta.read_text())
    del stored["config"]["reach_aware"], stored["config"]["plan"]["ascent_margin"]
    meta.write_text(json.dumps(stored))
    main(args)
    assert json.loads((ev / "test" / "results.json").read_text())["summary"] == results["summary"]
    del stored["config"]["plan"]["stop_tolerance"], stored["config"]["plan"]["stop_patience"]
    meta.write_text(json.dumps(stored))  # before the steps could stop: it ran all of them
    assert "another config" in _fails(args, capsys)
    stored["config"]["plan"]["stop_tolerance"] = PlanConfig().stop_tolerance
    meta.write_text(json.dumps(stored))
    main([*args[:6], "1", *args[7:]])  # fewer scenes: the first record, reused
    assert json.loads((ev / "test" / "results.json").read_text())["scenes"] == results["scenes"][:1]
    assert "another config" in _fails([*args, "--iters", "4"], capsys)
    stored["weights"] = "0" * 64  # another model trained into the same folder: not resumed
    meta.write_text(json.dumps(stored))
    assert "another config, model, weights or trial" in _fails(args, capsys)
    assert "reach_aware needs an arm" in _fails([*args, "--reach-aware"], capsys)
    main(["card", "--model", str(model), "--evaluation", str(ev / "grasp_evaluation.json"),
          "--command", "sbi-grasp train --ensemble 2"])  # fmt: skip
    card = (model / "MODEL.md").read_text()
    assert "sbi-grasp train --ensemble 2" in card and "| 1 | 1 |" in card
    assert "outcome mix" in card and "geometric baseline" in card
    assert "Hand: `robotiq_3f`" in card
    scenes = json.loads((model / "train.json").read_text())["data_scenes"]
    assert f"labelled by code: {code_version()} ({scenes} scenes)" in card
    assert card.count("### test, floating hand") == 1
    assert "success, <= 1 recomputes (95% CI)" in card
    report = str(ev / "grasp_evaluation.json")  # several reports (the hand's, the arm's): each
    main(["card", "--model", str(model), "--evaluation", report, report])
    assert (model / "MODEL.md").read_text().count("### test, floating hand") == 2


def test_calibrate_fits_on_held_out_scenes_and_the_planner_applies_it(trained, tmp_path, capsys):
    import shutil

    import torch

    from simulators.grasping.context import scene_context
    from simulators.grasping.model.files import model_calibration
    from simulators.grasping.planning import GraspPlanner

    _, _, trained_model, _ = trained
    model = tmp_path / "model"
    shutil.copytree(trained_model, model)
    out = tmp_path / "calibrate"
    args = ["calibrate", "--model", str(model), "--out", str(out), "--scenes", "3", *SMALL_PLAN]
    for wrong, says in (
        (args[:1] + args[3:], "required: --model"),
        ([*args, "--method", "prior"], "invalid choice: 'prior'"),  # a baseline has no logit
    ):
        with pytest.raises(SystemExit):
            main(wrong)
        assert says in capsys.readouterr().err
    main(args)
    printed = capsys.readouterr().out
    assert "map grasps on" in printed and "val scenes" in printed
    calibration = model_calibration(model)
    assert calibration is not None and calibration.object_set == "val"
    assert calibration.method == "map" and calibration.slope > 0
    fit = json.loads((out / "calibration.json").read_text())
    assert fit["grasps"] == calibration.grasps == len(list((out / "scenes").glob("*.json")))
    load_model(model)  # model.json's digest was renewed with the calibration in it
    main(["card", "--model", str(model)])
    assert f"p = sigmoid({calibration.slope:.3f} l" in (model / "MODEL.md").read_text()
    planner = GraspPlanner.load(model)
    assert planner.calibration == calibration
    with GraspSimulator("test") as sim:
        scene = sim.sample_scene(0)
        h = sim.prior(scene).sample((5,)).float()
        context = scene_context(scene)
    logit = planner.success_logit(h, context)
    # prior draws keep the classifier's probability; the map is for the planner's grasps
    torch.testing.assert_close(planner.success_probability(h, context), torch.sigmoid(logit))
    torch.testing.assert_close(
        planner.success_probability(h, context, planned=True),
        torch.sigmoid(calibration.slope * logit + calibration.intercept),
    )
    # an evaluation reports the planned grasps through the map, the prior draws without it
    from simulators.grasping.evaluate import EvalConfig, evaluate_planner

    config = EvalConfig(num_scenes=1, methods=("best_of_prior", "prior"), max_recomputes=0,
                        calibration_grasps=3, plan=planner.config)  # fmt: skip
    record = evaluate_planner(planner, config, show_progress=False)["scenes"][0]
    with GraspSimulator("test") as sim:
        scene = sim.sample_scene(record["seed"])
        torch.manual_seed(scene.seed)  # the draws of the evaluation's reliability
        draws = sim.prior(scene).sample((3,)).double().numpy()
        context = scene_context(scene)
    raw = planner.success_probability(draws, context)
    assert record["calibration"]["p_success"] == pytest.approx(raw.tolist(), abs=1e-5)
    for method, planned in (("best_of_prior", True), ("prior", False)):
        a = record[method]["attempts"][0]
        expected = planner.success_probability(torch.tensor([a["h"]]), context, planned=planned)
        assert a["p_success"] == pytest.approx(float(expected), abs=1e-5), method
    meta = json.loads((model / "model.json").read_text())  # an edited calibration is refused
    meta["calibration"]["slope"] = 1.0
    (model / "model.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="edited after it was saved"):
        GraspPlanner.load(model)


def test_rescoring_reports_the_records_through_a_new_calibration(trained, tmp_path, capsys):
    import math
    import shutil

    from simulators.grasping.model.calibration import SuccessCalibration
    from simulators.grasping.model.files import write_calibration

    _, _, trained_model, _ = trained
    model = tmp_path / "model"
    shutil.copytree(trained_model, model)
    ev = tmp_path / "eval"
    args = ["evaluate", "--model", str(model), "--out", str(ev), "--scenes", "2", "--methods",
            "best_of_prior", "prior", "--calibration-grasps", "2", *SMALL_PLAN]  # fmt: skip
    main(args)
    before = json.loads((ev / "test" / "results.json").read_text())
    records = {p.name: p.read_text() for p in (ev / "test" / "scenes").glob("*.json")}
    calibration = SuccessCalibration(0.5, -1.0, 40, 10, "val", "best_of_prior", "t")
    write_calibration(model, calibration)
    planner = GraspPlanner.load(model)
    report = tmp_path / "report"
    main([*args, "--rescore", "--report", str(report)])
    after = json.loads((ev / "test" / "results.json").read_text())
    assert after == before  # the run's own files are left as they were
    assert {p.name: p.read_text() for p in (ev / "test" / "scenes").glob("*.json")} == records
    rescored = json.loads((report / "grasp_evaluation.json").read_text())["test"]["summary"]
    for method in ("best_of_prior", "prior"):  # the same outcomes
        assert (
            rescored["methods"][method]["first_rate"]
            == before["summary"]["methods"][method]["first_rate"]
        )
    from simulators.grasping.evaluate import rescore_evaluation

    again = rescore_evaluation(planner, ev / "test", show_progress=False)
    old = {r["seed"]: r for r in before["scenes"]}
    for record in (r for r in again["scenes"] if r["status"] == "ok"):
        was = old[record["seed"]]
        for method in ("best_of_prior", "prior"):
            a, b = record[method]["attempts"][0], was[method]["attempts"][0]
            assert a["h"] == b["h"] and a["reason"] == b["reason"]
            if method == "prior":  # a prior draw: the classifier's own probability
                assert a["p_success"] == pytest.approx(b["p_success"], abs=1e-6)
            else:  # the planned grasp: through the new map
                logit = math.log(b["p_success"] / (1 - b["p_success"]))
                expected = 1 / (1 + math.exp(-(0.5 * logit - 1.0)))
                assert a["p_success"] == pytest.approx(expected, abs=1e-5)
        assert record["calibration"] == was["calibration"]
    seed = again["scenes"][0]["seed"]  # a record that this model did not plan is refused
    path = ev / "test" / "scenes" / f"{seed}.json"
    record = json.loads(path.read_text())
    record["best_of_prior"]["attempts"][0]["h"][0] += 0.01
    path.write_text(json.dumps(record))
    assert f"scene {seed}" in _fails([*args, "--rescore"], capsys)
    assert "holds no evaluation" in _fails([*args[:4], str(tmp_path / "none"), *args[5:],
                                            "--rescore"], capsys)  # fmt: skip


def test_grasp_in_a_scene_and_from_depth_images(trained, tmp_path, capsys):
    _, _, model, _ = trained
    png = tmp_path / "grasp.png"
    main(["grasp", "--model", str(model), "--seed", "3", "--out", str(png), *SMALL_PLAN])
    assert png.is_file() and (tmp_path / "grasp_tsdf.png").is_file()
    with GraspSimulator("test") as sim:
        scene = sim.sample_scene(1003)
    for unit in ("m", "mm"):
        folder = write_depth_folder(tmp_path / f"views_{unit}", scene.depths, scene.intrinsics,
                                    scene.extrinsics, depth_unit=unit)  # fmt: skip
        data = read_depth_folder(folder, unit)
        assert data["depths"].shape == scene.depths.shape
        volume = tsdf_from_folder(folder, unit)
        # the simulator's own views give back its TSDF (mm rounding moves a few voxels a bit)
        assert np.abs(volume.grid - scene.tsdf).mean() < 0.02
        out = tmp_path / f"depth_{unit}.png"
        main(["grasp", "--model", str(model), "--depth", str(folder), "--depth-unit", unit,
              "--out", str(out), *SMALL_PLAN])  # fmt: skip
        assert out.is_file()
        line = capsys.readouterr().out
        assert "map grasp h = " in line and "predicted p(success)" in line
    with pytest.raises(ValueError, match="unit|median"):
        tsdf_from_folder(tmp_path / "views_m", "mm")
    with pytest.raises(FileNotFoundError, match="cameras.json"):
        read_depth_folder(tmp_path)


def test_bad_options_fail_before_any_file_is_written(trained, tmp_path, capsys):
    _, data, model, train = trained
    out = tmp_path / "m"
    bad = ["train", "--data", str(data), "--out", str(out), "--epochs", "1", "--quiet"]
    assert "learning_rate must be a positive number" in _fails([*bad, "--lr", "-1"], capsys)
    for view in (["2", "2"], ["2", "0", "2"]):
        assert "--hand-view takes three" in _fails([*bad, "--hand-view", *view], capsys)
    assert not out.exists()
    # a train.json left by a run that failed before its first epoch guards nothing
    out.mkdir()
    (out / "train.json").write_text('{"options": {"learning_rate": -1}}')
    main([*bad, "--ensemble", "1", "--scenes-per-batch", "2"])
    assert (out / "model.pt").is_file()
    ev = tmp_path / "eval"
    typo = ["evaluate", "--model", str(model), "--out", str(ev), "--scenes", "1",
            "--object-set", "test", "nosuchset", *SMALL_PLAN]  # fmt: skip
    assert "nosuchset" in _fails(typo, capsys)
    assert not ev.exists()  # refused before the first set was evaluated
    grasp = ["grasp", "--model", str(model), "--object-set", "nosuchset", "--out",
             str(tmp_path / "g" / "g.png"), *SMALL_PLAN]  # fmt: skip
    assert "nosuchset" in _fails(grasp, capsys)
    assert not (tmp_path / "g").exists()


def test_errors_name_the_subcommand_and_threads_below_one_are_refused(tmp_path, capsys):
    # card's own --command option must not replace the subcommand's name in the message
    err = _fails(["card", "--model", str(tmp_path), "--command", "sbi-grasp train"], capsys)
    assert err.startswith("sbi-grasp card: error: ") and "no train.json" in err
    with pytest.raises(SystemExit) as stop:
        main(["card", "--model", str(tmp_path), "--threads", "0"])
    assert stop.value.code == 2
    assert "--threads must be >= 1, got 0" in capsys.readouterr().err
    ev = tmp_path / "ev"  # scene seeds are >= 0: refused before any record is written
    err = _fails(["evaluate", "--seed", "-1", "--out", str(ev), *SMALL_PLAN], capsys)
    assert "seed must be >= 0, got -1" in err and not ev.exists()


def test_card_refuses_a_file_that_is_not_an_evaluation_report(tmp_path, capsys):
    model = tmp_path / "model"
    model.mkdir()
    shutil.copyfile(pretrained_model_path() / "train.json", model / "train.json")
    for name, text in (("other.json", '{"a": 1}'), ("eval_config.json", '{"config": {}}'),
                       ("broken.json", '{"test": ')):  # fmt: skip
        (tmp_path / name).write_text(text)
        err = _fails(["card", "--model", str(model), "--evaluation", str(tmp_path / name)], capsys)
        assert name in err and ("not a report" in err or "not valid JSON" in err), err
    assert not (model / "MODEL.md").exists()


def test_the_hand_is_chosen_by_name_and_checked_against_data_and_model(
    trained, tmp_path, capsys, monkeypatch
):
    _, data, model, _ = trained
    plan = ["--out", str(tmp_path / "g.png"), *SMALL_PLAN]
    unknown = _fails(["grasp", "--hand", "thumb", *plan], capsys)
    assert "unknown hand 'thumb'" in unknown and "parallel_jaw, robotiq_3f" in unknown
    other = _fails(["grasp", "--model", str(model), "--hand", "parallel_jaw", *plan], capsys)
    assert "plans for the hand 'robotiq_3f', not 'parallel_jaw'" in other
    shipped = GraspPlanner.pretrained(hand="parallel_jaw")  # each hand ships its own model
    assert shipped.network_config.hand == "parallel_jaw" and len(shipped.estimator) == 4
    monkeypatch.setattr(planning, "pretrained_model_path", lambda hand: tmp_path / "none" / hand)
    assert "no shipped grasp model for the hand 'parallel_jaw'" in _fails(
        ["evaluate", "--hand", "parallel_jaw", "--out", str(tmp_path / "ev"), *SMALL_PLAN],
        capsys,
    )
    refused = _fails(["train", "--data", str(data), "--out", str(tmp_path / "m"),
                      "--hand", "parallel_jaw", "--quiet"], capsys)  # fmt: skip
    assert "holds trials of the hand 'robotiq_3f'" in refused
    assert not (tmp_path / "m").exists() and not (tmp_path / "g.png").exists()
    jaw = tmp_path / "jaw"
    main(["generate", "--out", str(jaw), "--scenes", "1", "--grasps", "4", "--hand",
          "parallel_jaw", "--quiet", "--workers", "1"])  # fmt: skip
    config = json.loads((jaw / "dataset.json").read_text())["config"]
    assert config["trial_version"].startswith("parallel_jaw/1-")
    assert "--hand parallel_jaw" in (jaw / "DATASET.md").read_text()  # the command extending it


def test_summary_and_intervals_of_records():
    def attempt(reason):
        return {"h": [0.0] * 7, "reason": reason, "seconds": 0.5, "p_success": 0.4}

    record = {"seed": 1, "status": "ok", "calibration": {"p_success": [0.05, 0.95],
                                                        "success": [False, True]}}  # fmt: skip
    for method, reasons in (("map", ["collision", "success"]), ("mle", ["no_contact"])):
        record[method] = {
            "attempts": [attempt(r) for r in reasons],
            "first": reasons[0] == "success",
            "final": reasons[-1] == "success",
        }
    summary = summarize_evaluation([record, {"seed": 2, "status": "skipped"}], ("map", "mle"))
    s = summary["methods"]["map"]
    assert (s["n"], s["first_rate"], s["final_rate"], s["mean_attempts"]) == (1, 0.0, 1.0, 2.0)
    assert s["final_reasons"] == {"success": 1} and summary["skipped"] == 1
    bins = summary["reliability"]["prior_draws"]
    assert bins[0]["n"] == 1 and bins[0]["rate"] == 0.0 and bins[-1]["rate"] == 1.0
    assert "100.0%" in format_results(summary)
    assert "success, after recomputes (95% CI)" in format_results(summary)  # limit not recorded
    low, high = wilson_interval(90, 100)
    assert abs(low - 0.8256) < 1e-3 and abs(high - 0.9448) < 1e-3
    assert wilson_interval(0, 0) == (0.0, 1.0) and wilson_interval(0, 10)[0] == 0.0
    assert summary["paired"]["map-mle"]["wins"] == 1
    assert "MAP (r x prior) - MLE (r only)" in format_results(summary)
    assert "Calibration of the planned" not in format_results(summary)  # no bin of 30 grasps
    lines = "\n".join(format_reliability(summary, min_count=2))  # planned: 2 at 0.4, none held
    assert "| 0.4-0.5 | 2 | 0.400 | 0.000 | +0.400 |" in lines and "Largest gap: +0.400" in lines


def test_paired_difference_counts_only_discordant_scenes():
    # 6 scenes only A succeeds, 1 only B, 3 both: d = 0.5, McNemar p = 2 * 8 / 128.
    outcomes = [(True, False)] * 6 + [(False, True)] + [(True, True)] * 3
    records = [{"a": {"final": x}, "b": {"final": y}} for x, y in outcomes]
    d = paired_difference(records + [{"a": {"final": True}}], "a", "b")
    assert (d["n"], d["wins"], d["losses"]) == (10, 6, 1)
    assert d["difference"] == 0.5 and abs(d["p_value"] - 0.125) < 1e-12
    half = 1.959964 * (7 - 10 * 0.25) ** 0.5 / 10
    assert abs(d["ci"][0] - (0.5 - half)) < 1e-12 and abs(d["ci"][1] - (0.5 + half)) < 1e-12
    # 2 of 3 scenes where only A succeeds: the Wald interval would pass +100%
    few = [{"a": {"final": x}, "b": {"final": y}} for x, y in [(True, False)] * 2 + [(True, True)]]
    assert paired_difference(few, "a", "b")["ci"][1] == 1.0
