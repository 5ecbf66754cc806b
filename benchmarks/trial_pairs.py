"""The (h, z) pairs of the trial convergence study (``trial_convergence.py``).

Test-set scenes z_j = scene_seed(1000, j) (the evaluation's scenes); per scene, ``--prior``
draws of the default grasp prior p(h | V) (torch seed j) and ``--planned`` grasps planned by the
shipped model (``GraspPlanner.pretrained()``): the first by "map", the others by
"best_of_prior" with seeds 10^4 k + j. Scenes whose V the prior cannot sample are skipped.
Only the scene seed and h are stored: a trial needs z (rebuilt from the seed by
``sample_latent``) and h, never the images.

Writes benchmarks/results/trial_convergence_pairs.json (another hand's:
trial_convergence_pairs_<hand>.json; a hand without a shipped model gets prior draws only,
``--planned 0``); run:
    .venv/bin/python benchmarks/trial_pairs.py [--pairs 520] [--hand parallel_jaw --prior 4
        --planned 0]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from tqdm import tqdm

from simulators.grasping import GraspSimulator, check_grasps
from simulators.grasping.data.shards import scene_seed
from simulators.grasping.hand.hands import DEFAULT_HAND
from simulators.grasping.planning import GraspPlanner

RESULTS = Path(__file__).parent / "results"
PAIRS = RESULTS / "trial_convergence_pairs.json"


def pairs_path(hand: str = DEFAULT_HAND) -> Path:
    """Where the pairs of ``hand`` are stored (the Robotiq 3F's: ``PAIRS``)."""
    return PAIRS if hand == DEFAULT_HAND else RESULTS / f"trial_convergence_pairs_{hand}.json"


def make_pairs(
    num_pairs: int,
    prior: int = 2,
    planned: int = 2,
    object_set: str = "test",
    hand: str = DEFAULT_HAND,
):
    """[{"seed", "kind" ("prior" | "planned"), "h" (7 floats)}], scene by scene; ``hand``'s
    prior and shipped model (``planned`` 0: prior draws only, for a hand without one)."""
    sim = GraspSimulator(object_set, hand=hand)
    planner = GraspPlanner.pretrained(hand=hand) if planned else None
    pairs: list[dict] = []
    j = 0
    with tqdm(total=num_pairs, desc="pairs") as bar:
        while len(pairs) < num_pairs:
            seed = scene_seed(1000, j)
            j += 1
            try:
                scene = sim.sample_scene(seed)
                draws = check_grasps(sim.prior_grasps(scene, prior, j))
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


def load_pairs(hand: str = DEFAULT_HAND) -> list[dict]:
    """The stored pairs of ``hand`` (``make_pairs``)."""
    return json.loads(pairs_path(hand).read_text())["pairs"]


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--pairs", type=int, default=520)
    p.add_argument("--set", default="test")
    p.add_argument("--hand", default=DEFAULT_HAND)
    p.add_argument("--prior", type=int, default=2, help="prior draws per scene")
    p.add_argument("--planned", type=int, default=2, help="grasps planned per scene (0: none)")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    pairs = make_pairs(args.pairs, args.prior, args.planned, args.set, args.hand)
    RESULTS.mkdir(exist_ok=True)
    path = pairs_path(args.hand)
    path.write_text(json.dumps({"object_set": args.set, "hand": args.hand, "pairs": pairs}))
    print(f"{len(pairs)} pairs from {len({q['seed'] for q in pairs})} scenes -> {path}")


if __name__ == "__main__":
    main()
