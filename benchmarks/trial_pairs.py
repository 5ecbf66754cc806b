"""The (h, z) pairs of the trial convergence study (``trial_convergence.py``).

Test-set scenes z_j = scene_seed(1000, j) (the evaluation's scenes); per scene, ``--prior``
draws of the default grasp prior p(h | V) (torch seed j) and ``--planned`` grasps planned by the
shipped model (``GraspPlanner.pretrained()``): the first by "map", the others by
"best_of_prior" with seeds 10^4 k + j. Scenes whose V the prior cannot sample are skipped.
Only the scene seed and h are stored: a trial needs z (rebuilt from the seed by
``sample_latent``) and h, never the images.

Writes benchmarks/results/trial_convergence_pairs.json; run:
    .venv/bin/python benchmarks/trial_pairs.py [--pairs 520]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from tqdm import tqdm

from simulators.grasping import GraspSimulator, check_grasps
from simulators.grasping.data.shards import scene_seed
from simulators.grasping.planning import GraspPlanner

RESULTS = Path(__file__).parent / "results"
PAIRS = RESULTS / "trial_convergence_pairs.json"


def make_pairs(num_pairs: int, prior: int = 2, planned: int = 2, object_set: str = "test"):
    """[{"seed", "kind" ("prior" | "planned"), "h" (7 floats)}], scene by scene."""
    sim = GraspSimulator(object_set)
    planner = GraspPlanner.pretrained()
    pairs: list[dict] = []
    j = 0
    with tqdm(total=num_pairs, desc="pairs") as bar:
        while len(pairs) < num_pairs:
            seed = scene_seed(1000, j)
            j += 1
            try:
                scene = sim.sample_scene(seed)
                torch.manual_seed(j)
                draws = check_grasps(sim.prior(scene).sample((prior,)).double().numpy())
            except ValueError:
                continue
            hs = [("prior", h) for h in draws]
            for k in range(planned):
                method = "map" if k == 0 else "best_of_prior"
                hs.append(("planned", planner.plan(scene, method, seed=10_000 * k + j).h))
            for kind, h in hs:
                pairs.append({"seed": seed, "kind": kind, "h": [float(v) for v in h]})
            bar.update(len(hs))
    sim.close()
    return pairs


def load_pairs(path: Path = PAIRS) -> list[dict]:
    """The stored pairs (``make_pairs``)."""
    return json.loads(Path(path).read_text())["pairs"]


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--pairs", type=int, default=520)
    p.add_argument("--set", default="test")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    pairs = make_pairs(args.pairs, object_set=args.set)
    RESULTS.mkdir(exist_ok=True)
    PAIRS.write_text(json.dumps({"object_set": args.set, "pairs": pairs}))
    print(f"{len(pairs)} pairs from {len({q['seed'] for q in pairs})} scenes -> {PAIRS}")


if __name__ == "__main__":
    main()
