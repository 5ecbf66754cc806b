r"""Evaluation of planned grasps on unseen scenes (``sbi-grasp evaluate``).

Scene :math:`j` of an evaluation is ``scene_seed(seed, j)`` of an object set; every method plans
on the same scenes, from the same prior draws (seed per scene and attempt), and every planned
grasp is executed by the simulator. Methods: ``map``, ``mle``, ``best_of_prior``, ``prior`` (a
random prior draw) and ``geometric`` (:func:`~simulators.grasping.baselines.geometric_grasp`).

Recomputing (paper: at most 3 times when the path planner fails): a grasp whose trial ends in a
failure the planner could have seen coming (``collision`` for the floating hand; with the arm
also ``unreachable``, ``no_path``, ``arm_collision``) is planned again from fresh prior draws,
at most ``max_recomputes`` times; success is reported at the first try and after recomputing.
The geometric baseline is deterministic and gets one try.

Per cell (object set x method): the success rate with its 95% Wilson interval
(:func:`~simulators.grasping.results.wilson_interval`), the outcome reasons, the planning time
(median and 90th percentile, first attempts). Calibration: for every planned grasp and for
``calibration_grasps`` random prior draws per scene, the predicted :math:`p(S{=}1 \mid h, V)`
(:meth:`GraspPlanner.success_probability`: through the model's calibration for the grasps
of ``map``, ``mle`` and ``best_of_prior``, the classifier's own for prior draws and the
geometric grasp) against the realised outcome (a reliability plot).

Resuming: each scene's record is written to ``out/scenes/<seed>.json`` when done and read back
when the evaluation is run again with the same config and model (its name and the digest of
its weights).

Rescoring (:func:`rescore_evaluation`): a calibration is a monotone map of the logit, so a new
one changes neither the planned grasps nor their outcomes, only the reported
:math:`p(S{=}1 \mid h, V)`. The records of an evaluation are then read back, each scene is
rebuilt from its seed and every attempt's prediction is computed again by the planner, with no
planning and no trial. The planner must be the model that planned them: every attempt's
:math:`\log r(S{=}1 \mid h, V)` is recomputed and has to match the record's.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from simulators.grasping.baselines import geometric_grasp
from simulators.grasping.context import scene_context
from simulators.grasping.data.shards import scene_seed, write_json_atomic
from simulators.grasping.hand.version import trial_version
from simulators.grasping.model.files import weights_digest
from simulators.grasping.plan_config import PlanConfig
from simulators.grasping.results import EVAL_METHODS, PLANNING_METHODS, summarize_evaluation
from simulators.grasping.simulator import GraspSimulator

__all__ = ["EvalConfig", "RECOMPUTE_ON", "evaluate_planner", "rescore_evaluation"]

RECOMPUTE_ON = ("collision", "unreachable", "no_path", "arm_collision")


@dataclass(frozen=True)
class EvalConfig:
    """An evaluation: which scenes, which methods, the planning protocol.

    Args:
        object_set: the simulator's object set.
        num_scenes: scene seeds tried (scenes with no object or no feasible grasp are skipped
            and counted).
        seed: base seed, scene j is ``scene_seed(seed, j)``.
        methods: a subset of :data:`EVAL_METHODS`.
        max_recomputes: replans after a failure the planner could have foreseen.
        calibration_grasps: random prior draws simulated per scene for the reliability plot.
        arm: None (the floating hand) or ``"ur5"``.
        plan: the planning protocol.
        reach_aware: with the arm, the learned methods plan with its reach: they pass
            ``feasible = cell.feasibility(h) == "ok"`` (IK and a path, no physics) to
            :meth:`~simulators.grasping.planning.GraspPlanner.plan_context`.
    """

    object_set: str = "test"
    num_scenes: int = 200
    seed: int = 1000
    methods: tuple[str, ...] = EVAL_METHODS
    max_recomputes: int = 3
    calibration_grasps: int = 16
    arm: str | None = None
    plan: PlanConfig = field(default_factory=PlanConfig)
    reach_aware: bool = False

    def __post_init__(self) -> None:
        bad = [m for m in self.methods if m not in EVAL_METHODS]
        if bad or not self.methods:
            raise ValueError(f"methods must be a non-empty subset of {EVAL_METHODS}, got {bad}")
        if self.num_scenes < 1 or self.max_recomputes < 0 or self.calibration_grasps < 0:
            raise ValueError("num_scenes must be >= 1, max_recomputes, calibration_grasps >= 0")
        if self.seed < 0:  # scene j is scene_seed(seed, j), a scene seed >= 0
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        if self.reach_aware and self.arm is None:
            raise ValueError("reach_aware needs an arm (arm='ur5')")


#: Plan fields whose default differs from what a config that predates them was run with: the
#: ascent ran all its steps before ``stop_tolerance`` was added.
PREDATED_PLAN = {"stop_tolerance": None}


def _with_defaults(stored: dict) -> dict:
    """A stored ``eval_config.json`` with the fields it predates (added to ``EvalConfig`` or
    ``PlanConfig`` since) at what it was run with: their defaults, or ``PREDATED_PLAN``."""
    defaults = json.loads(json.dumps(asdict(EvalConfig())))
    config = {**{k: v for k, v in defaults.items() if k != "num_scenes"}, **stored["config"]}
    config["plan"] = {**defaults["plan"], **PREDATED_PLAN, **stored["config"].get("plan", {})}
    return {**stored, "config": config}


def _planner_hand(planner) -> str | None:
    """The hand the planner's model plans for (None: the simulator's default hand)."""
    network = getattr(planner, "network_config", None)
    return network.hand if network is not None else None


def _results(config: dict, records: list[dict], trial: str) -> dict:
    """An evaluation's ``{"config", "scenes", "summary"}`` from its per-scene records."""
    summary = summarize_evaluation(records, config["methods"])
    summary = {**summary, "trial_version": trial, "max_recomputes": config["max_recomputes"]}
    return {"config": config, "scenes": records, "summary": summary}


def _attempt(
    sim, planner, scene, context, method: str, seed: int, reach_aware: bool = False
) -> dict:
    start, cpu = time.perf_counter(), time.process_time()
    if method == "geometric":
        h = geometric_grasp(scene.volume, hand=sim.hand)
    else:
        feasible = None
        if reach_aware and sim.cell is not None:
            sim.cell.set_scene(scene.latent, scene.fine_volume)  # (a no-op when current)
            feasible = lambda h: sim.cell.feasibility(h) == "ok"  # noqa: E731
        h = planner.plan_context(context, method, seed, feasible).h
    seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
    outcome = sim.simulate(h, scene)
    return {
        "h": h.tolist(),
        "log_r": float(planner.log_ratio(h, context)),
        "p_success": float(
            planner.success_probability(h, context, planned=method in PLANNING_METHODS)
        ),
        "reason": outcome.reason,
        "seconds": seconds,
        "cpu_seconds": cpu,
    }


def _evaluate_scene(sim, planner, scene, config: EvalConfig) -> dict:
    context = scene_context(scene)
    record = {"seed": scene.seed, "object": scene.latent.object_name, "status": "ok"}
    for method in config.methods:
        attempts = []
        tries = 1 if method == "geometric" else config.max_recomputes + 1
        for attempt in range(tries):
            a = _attempt(sim, planner, scene, context, method, scene.seed * 10 + attempt,
                         config.reach_aware)  # fmt: skip
            attempts.append(a)
            if a["reason"] not in RECOMPUTE_ON:
                break
        record[method] = {
            "attempts": attempts,
            "first": attempts[0]["reason"] == "success",
            "final": attempts[-1]["reason"] == "success",
        }
    if config.calibration_grasps:
        hs = sim.prior_grasps(scene, config.calibration_grasps, scene.seed)
        outcomes = sim.simulate_many(hs, scene)
        record["calibration"] = {
            "p_success": planner.success_probability(hs, context).tolist(),  # prior draws
            "success": [bool(o.success) for o in outcomes],
        }
    return record


def evaluate_planner(
    planner,
    config: EvalConfig | None = None,
    out: str | os.PathLike | None = None,
    model_id: str | None = None,
    show_progress: bool = True,
) -> dict:
    """Plan and simulate grasps on ``config.num_scenes`` unseen scenes (module docstring).

    Args:
        planner: a :class:`~simulators.grasping.planning.GraspPlanner` (its ``config`` is
            replaced by ``config.plan``).
        out: folder for the per-scene records and ``results.json`` (resumed when it holds the
            same config, up to ``num_scenes``, ``model_id`` and weights: the digest of
            ``planner.estimator``, so that a model retrained under the same name starts anew).
        model_id: names the model in ``out/eval_config.json`` (e.g. its folder).

    Returns:
        ``{"config", "scenes": [records], "summary"}``.
    """
    from tqdm.auto import tqdm

    config = config or EvalConfig()
    planner.config = config.plan
    hand = _planner_hand(planner)
    trial = trial_version(hand=hand)  # that hand's default trial runs every attempt
    cache = None
    if out is not None:
        cache = Path(out) / "scenes"
        cache.mkdir(parents=True, exist_ok=True)
        meta = Path(out) / "eval_config.json"
        # Scene j is the same whatever the number of scenes: a longer (or shorter) run of the
        # same evaluation reuses the records.
        same = {k: v for k, v in asdict(config).items() if k != "num_scenes"}
        # The weights' digest, beside the name: a model retrained or shipped anew under the
        # same folder or name must not inherit the records of the one before it.
        weights = weights_digest(planner.estimator)
        wanted = {"config": same, "model": model_id, "weights": weights, "trial": trial}
        wanted = json.loads(json.dumps(wanted))
        if meta.is_file() and _with_defaults(json.loads(meta.read_text())) != wanted:
            raise ValueError(
                f"{str(out)!r} holds an evaluation with another config, model, weights or "
                f"trial (this one runs trial {trial}); use another --out or delete it"
            )
        write_json_atomic(meta, wanted)
    records = []
    with GraspSimulator(config.object_set, arm=config.arm, hand=hand) as sim:
        for j in tqdm(range(config.num_scenes), desc=f"evaluating {config.object_set}",
                      unit="scene", disable=not show_progress):  # fmt: skip
            seed = scene_seed(config.seed, j)
            path = None if cache is None else cache / f"{seed}.json"
            if path is not None and path.is_file():
                records.append(json.loads(path.read_text()))
                continue
            try:
                record = _evaluate_scene(sim, planner, sim.sample_scene(seed), config)
            except ValueError as err:  # no object in V, or no feasible grasp in the prior
                record = {"seed": seed, "status": "skipped", "reason": str(err)[:200]}
            if path is not None:
                write_json_atomic(path, record)
            records.append(record)
    results = _results(asdict(config), records, trial)
    if out is not None:
        write_json_atomic(Path(out) / "results.json", results)
    return results


#: How far a recomputed log r may be from the record's (float32 sums in another order).
RESCORE_TOLERANCE = 1e-3


def rescore_evaluation(planner, out: str | os.PathLike, show_progress: bool = True) -> dict:
    """The evaluation in ``out`` with every attempt's ``p_success`` computed again by
    ``planner`` (module docstring: rescoring); ``out`` is left as it is.

    The attempts of the planning methods (:data:`PLANNING_METHODS`) go through the planner's
    calibration, the others through the classifier's own probability, as in
    :func:`evaluate_planner`. The prior draws of the reliability plot keep their records: no
    calibration applies to them.

    Args:
        planner: the :class:`~simulators.grasping.planning.GraspPlanner` that planned the
            records, with the calibration to report them through.
        out: a folder written by :func:`evaluate_planner` (its ``eval_config.json`` and
            ``scenes/``).

    Returns:
        ``{"config", "scenes": [records], "summary"}``, as :func:`evaluate_planner`.

    Raises:
        ValueError: ``out`` holds no evaluation, or an attempt's log r differs from its record
            (another model planned it, or the scene is rebuilt differently): the scene's seed
            and both values are named.
    """
    from tqdm.auto import tqdm

    meta = Path(out) / "eval_config.json"
    if not meta.is_file():
        raise ValueError(f"{str(out)!r} holds no evaluation (no eval_config.json)")
    stored = _with_defaults(json.loads(meta.read_text()))
    paths = sorted((Path(out) / "scenes").glob("*.json"), key=lambda p: int(p.stem))
    records = [json.loads(path.read_text()) for path in paths]
    config = {**stored["config"], "num_scenes": len(records)}
    with GraspSimulator(
        config["object_set"], arm=config["arm"], hand=_planner_hand(planner)
    ) as sim:
        for record in tqdm(records, desc=f"rescoring {config['object_set']}", unit="scene",
                           disable=not show_progress):  # fmt: skip
            if record["status"] != "ok":
                continue
            context = scene_context(sim.sample_scene(record["seed"]))
            for method in config["methods"]:
                for attempt in record[method]["attempts"]:
                    h = [attempt["h"]]
                    log_r = float(planner.log_ratio(h, context))
                    if abs(log_r - attempt["log_r"]) > RESCORE_TOLERANCE:
                        raise ValueError(
                            f"scene {record['seed']} of {str(out)!r}: {method}'s grasp has log r "
                            f"{log_r:.5f} under this model, {attempt['log_r']:.5f} in the "
                            "record; rescoring needs the model that planned it"
                        )
                    planned = method in PLANNING_METHODS
                    attempt["p_success"] = float(
                        planner.success_probability(h, context, planned=planned)
                    )
    return _results(config, records, stored["trial"])
