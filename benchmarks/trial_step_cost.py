"""What a physics step of the parked hand costs, and which of its parts pays for it.

The open hand of the default trial, parked out of the scene and touching nothing, is stepped
``--steps`` times in each of these states (CPU microseconds per step):

1. as a trial leaves it: position motors hold the 11 joints, the palm's fixed constraint holds
   the hand, the default solver iterations;
2. motors off (force 0): what the finger motors cost;
3. and 1 solver iteration: what the iterations cost;
4. and the constraint off (the hand falls freely): what the palm's constraint costs;
5. the same at the default iterations.

Run: .venv/bin/python benchmarks/trial_step_cost.py [--steps 3000]
"""

from __future__ import annotations

import argparse
import time

import pybullet as pb

from simulators.grasping.hand.trial import GraspTrial, TrialConfig


def _us_per_step(client: int, steps: int) -> float:
    t = time.process_time()
    for _ in range(steps):
        pb.stepSimulation(physicsClientId=client)
    return 1e6 * (time.process_time() - t) / steps


def main(argv=None) -> dict[str, float]:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--steps", type=int, default=3000)
    args = p.parse_args(argv)
    c = pb.connect(pb.DIRECT)
    pb.setGravity(0, 0, -9.81, physicsClientId=c)
    config = TrialConfig()
    trial = GraspTrial(c, config=config)
    trial.park()
    out = {"parked, motors hold": _us_per_step(c, args.steps)}
    joints = list(range(pb.getNumJoints(trial.hand, physicsClientId=c)))
    pb.setJointMotorControlArray(
        trial.hand, joints, pb.VELOCITY_CONTROL, forces=[0.0] * len(joints), physicsClientId=c
    )
    out["motors off"] = _us_per_step(c, args.steps)
    pb.setPhysicsEngineParameter(numSolverIterations=1, physicsClientId=c)
    out["motors off, 1 iteration"] = _us_per_step(c, args.steps)
    pb.changeConstraint(trial.constraint, maxForce=0.0, physicsClientId=c)
    out["motors and constraint off, 1 iteration"] = _us_per_step(c, args.steps)
    pb.setPhysicsEngineParameter(numSolverIterations=config.solver_iterations, physicsClientId=c)
    out[f"motors and constraint off, {config.solver_iterations} iterations"] = _us_per_step(
        c, args.steps
    )
    pb.disconnect(physicsClientId=c)
    for k, v in out.items():
        print(f"{k}: {v:.0f} us / step")
    return out


if __name__ == "__main__":
    main()
