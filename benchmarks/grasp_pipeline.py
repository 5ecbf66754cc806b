"""A MAP that pays off: what each change to the planner does to realised success.

On the same unseen ``test`` scenes (scene_seed(1000, j)) and the same prior draws, one trained
model plans with several MAP variants, and every planned grasp is executed; the reference is
the best of the 1000 prior draws ranked by the ensemble's r. Variants (``PlanConfig``):

- ``paper``: score = the ensemble's log-mean-exp of the members' ratios, 1 start, plain steps;
- ``mean`` / ``min``: the members' mean or minimum log r (conservative ensembles);
- ``keep``: the optimised grasp only where its log r is at least the best ranked draw's;
- ``starts8``: the 8 best draws optimised, the best kept;
- ``adam``: Riemannian Adam steps instead of plain ones;
- ``iters100``: 100 steps instead of 300 (the backtracking steps shrink fast; planning time);
- ``ratio-start``: the ascent starts from the draw ranked highest by r (the best-of-prior
  grasp) instead of the draw with the highest r x prior; ``+keep``: and the optimised grasp is
  kept only where its log r is at least the start's; ``+mean``: with the members' mean log r;
- ``default``: ``PlanConfig()``, the package's default (the ascent from the ranked draw, kept
  only where r rates it at least as high, at most 100 steps, stopped once 20 gained <= 1e-4);
  ``all-steps``: the default with every one of the 100 steps; ``smooth``: the default with the
  score averaged over hand-pose noise of 3 mm and 0.05 rad (``PlanConfig.smoothing``);
- with ``--noise-model``: a model trained with noise on h (``--position-noise``,
  ``--orientation-noise`` of ``sbi-grasp train``), paper protocol.

The first variant also plans the reference. Every row is compared with the reference on the
same scenes, pair by pair (``results.paired_difference``: the scenes where only one of the two
succeeds), and with the first variant.

Writes ``benchmarks/results/<--results>.{json,md}`` (default ``grasp_pipeline``); every scene
resumes from ``--out``.

    python benchmarks/grasp_pipeline.py --model runs/model --scenes 60
    python benchmarks/grasp_pipeline.py --model simulators/grasping/models/grasp --scenes 250 \
        --variants default all-steps --results grasp_pipeline_stopping
"""

# ruff: noqa: E402
import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse
import json
from dataclasses import replace
from pathlib import Path

import torch

from simulators.grasping import GraspPlanner
from simulators.grasping.evaluate import EvalConfig, evaluate_planner
from simulators.grasping.planning import PAPER_PROTOCOL, PlanConfig
from simulators.grasping.results import paired_difference, wilson_interval

RESULTS = Path(__file__).parent / "results"

VARIANTS = {
    "paper": PAPER_PROTOCOL,
    "mean": replace(PAPER_PROTOCOL, score="mean"),
    "min": replace(PAPER_PROTOCOL, score="min"),
    "keep": replace(PAPER_PROTOCOL, keep_best_draw=True),
    "mean+keep": replace(PAPER_PROTOCOL, score="mean", keep_best_draw=True),
    "starts8": replace(PAPER_PROTOCOL, num_to_optimize=8),
    "adam": replace(PAPER_PROTOCOL, optimizer="adam"),
    "iters100": replace(PAPER_PROTOCOL, num_iter=100),
    "ratio-start": replace(PAPER_PROTOCOL, start="ratio"),
    "ratio-start+keep": replace(PAPER_PROTOCOL, start="ratio", keep_best_draw=True),
    "ratio-start+keep+mean": replace(
        PAPER_PROTOCOL, start="ratio", keep_best_draw=True, score="mean"
    ),
    "default": PlanConfig(),
    "all-steps": PlanConfig(stop_tolerance=None),
    "smooth": PlanConfig(smoothing=(0.003, 0.05)),
}


def _cell(summary: dict, method: str) -> dict:
    s = summary["methods"][method]
    return {"n": s["n"], "successes": s["final_successes"], "rate": s["final_rate"],
            "ci": wilson_interval(s["final_successes"], s["n"]),
            "first_rate": s["first_rate"], "plan_s_median": s["plan_seconds_median"]}  # fmt: skip


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--model", required=True)
    p.add_argument("--noise-model", default=None, help="a model trained with noise on h")
    p.add_argument("--scenes", type=int, default=60)
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    p.add_argument("--out", default="runs/grasp_pipeline")
    p.add_argument("--results", default="grasp_pipeline", help="file stem in results/")
    args = p.parse_args()
    torch.set_num_threads(1)
    rows, records = {}, {}
    runs = [(name, args.model, VARIANTS[name]) for name in args.variants]
    if args.noise_model:
        runs.append(("noise-trained", args.noise_model, PAPER_PROTOCOL))
    first = runs[0][0]
    for name, model, plan in runs:
        methods = ("map", "best_of_prior") if name in (first, "noise-trained") else ("map",)
        config = EvalConfig(
            num_scenes=args.scenes, methods=methods, calibration_grasps=0, plan=plan
        )
        planner = GraspPlanner.load(model, plan)
        model_id = str(Path(model).resolve())
        result = evaluate_planner(planner, config, out=Path(args.out) / name, model_id=model_id)
        rows[name] = {m: _cell(result["summary"], m) for m in methods}
        records[name] = {r["seed"]: r for r in result["scenes"] if r.get("status") == "ok"}
        print(name, json.dumps(rows[name]), flush=True)
    RESULTS.mkdir(exist_ok=True)
    payload = {"model": args.model, "noise_model": args.noise_model, "scenes": args.scenes,
               "variants": {k: str(v) for k, v in VARIANTS.items()}, "rows": rows}  # fmt: skip
    ref = rows[first]["best_of_prior"]
    reference = {seed: r["best_of_prior"] for seed, r in records[first].items()}
    for name, by_seed in records.items():
        pairs = [{"map": r["map"], "best_of_prior": reference[seed],
                  "lead": records[first][seed]["map"]}
                 for seed, r in by_seed.items() if seed in reference]  # fmt: skip
        rows[name]["paired"] = paired_difference(pairs, "map", "best_of_prior")
        rows[name]["paired_first"] = paired_difference(pairs, "map", "lead")
    (RESULTS / f"{args.results}.json").write_text(json.dumps(payload, indent=2))
    lines = [
        "# A MAP that pays off (benchmarks/grasp_pipeline.py)",
        "",
        f"Model {args.model}; {args.scenes} unseen test scenes (scene_seed(1000, j)), the same "
        "prior draws for every row; success after up to 3 recomputes (first try in brackets), "
        "95% Wilson intervals. CPU, 1 thread, 2 shared cores.",
        "",
        "| variant | MAP success (1st try) | 95% CI | plan s (median) | MAP wins / losses "
        "against the reference, same scenes | paired difference (95% CI) | against "
        f"{first}: wins / losses, difference (95% CI) |",
        "|---|---|---|---|---|---|---|",
        f"| best of 1000 prior draws by r (reference) | {ref['rate']:.1%} "
        f"({ref['first_rate']:.1%}) | {ref['ci'][0]:.0%}-{ref['ci'][1]:.0%} | "
        f"{ref['plan_s_median']:.2f} | | | |",
    ]
    for name, row in rows.items():
        c = row["map"]
        cells = []
        for d in (row["paired"], row["paired_first"]):
            cells.append(f"{d['wins']} / {d['losses']} | {d['difference']:+.1%} ({d['ci'][0]:+.1%} "
                         f"to {d['ci'][1]:+.1%})" if d["n"] else " | ")  # fmt: skip
        versus = cells[1].replace(" | ", ", ", 1) if name != first else ""
        lines.append(f"| {name} | {c['rate']:.1%} ({c['first_rate']:.1%}) | "
                     f"{c['ci'][0]:.0%}-{c['ci'][1]:.0%} | {c['plan_s_median']:.2f} | "
                     f"{cells[0]} | {versus} |")  # fmt: skip
    (RESULTS / f"{args.results}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
