r"""Joint-space paths for the arm: RRT-Connect, shortcut smoothing, time parameterisation.

**Planning.** From q_0 (home) to q_g (the pre-grasp configuration) in Q (the joint limits), every
configuration checked by ``collision.ArmCollisionChecker`` against the table and V. An edge
q_a -> q_b is valid when the configurations on it, at most ``resolution`` apart (Euclidean,
rad), all are; the edge is checked in one batched call. The planner is OMPL's RRT-Connect
(Kuffner & LaValle 2000) through its nanobind bindings (``ompl`` 2.0), chosen over
``pybullet-planning``'s pure-Python RRT-Connect by ``benchmarks/arm_planning.py``; both
backends are kept (``PathPlannerConfig.backend``). The straight segment q_0 -> q_g is tried first.

The budget is a number of configuration checks (``max_checks``) rather than seconds, so that
a plan is a function of (q_0, q_g, V, seed) alone: OMPL's generators are reseeded from the
seed (``ompl.util.RNG.setSeed``) before a fresh problem is set up, and pybullet-planning draws
its samples from a seeded numpy generator. Why the resolution is safe: a 0.01 rad joint step
moves no point of the arm by more than about 1 cm (lever arms are below 1 m), so two checked
configurations with clearance >= ``margin`` (1 cm) leave the configurations between them
clear by about margin - 0.5 cm > 0 (the clearance is 1-Lipschitz in the points' positions).

**Smoothing.** OMPL's path simplifier (``ropeShortcutPath`` then ``reduceVertices``, seeded
like the planner), or for the other backend pybullet-planning's random shortcutting; the
result is checked again edge by edge.

**Time parameterisation.** The path's segments are followed one after the other, each with a
trapezoidal speed profile on the path parameter s in [0, 1] (all joints synchronised): for a
segment dq, the joint j with the largest |dq_j| / v_j limits the speed, v = speed_scale * v_j,
a = acceleration. The duration is T = D / v + v / a when D >= v^2 / a (cruise), else
2 sqrt(D / a) (triangle), D = |dq_j|. Every joint then moves at most at speed_scale times its
velocity limit. The trajectory is sampled at the control rate.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from simulators.grasping.robot.collision import ArmCollisionChecker

__all__ = ["PathPlannerConfig", "PathResult", "plan_path", "time_parameterise", "Trajectory"]


@dataclass(frozen=True)
class PathPlannerConfig:
    """Path planning parameters.

    Args:
        backend: "ompl" (RRT-Connect in OMPL) or "pybullet_planning" (its RRT-Connect).
        resolution: largest joint-space step between checked configurations on an edge (rad).
        max_checks: the planner's budget, in configuration checks.
        range: RRT-Connect's extension step (rad).
        simplify: shortcut-smooth the path.
        direct: try the straight segment start -> goal before the planner.
        speed_scale: fraction of the velocity limits the trajectory uses.
        acceleration: path acceleration of the dominant joint (rad/s^2).
        control_rate: samples per second of the trajectory (the physics rate).
    """

    backend: str = "ompl"
    resolution: float = 0.01
    max_checks: int = 30_000
    range: float = 0.5
    simplify: bool = True
    direct: bool = True
    speed_scale: float = 0.5
    acceleration: float = 3.0
    control_rate: float = 240.0

    def __post_init__(self) -> None:
        if self.backend not in ("ompl", "pybullet_planning"):
            raise ValueError(
                "PathPlannerConfig.backend must be 'ompl' or 'pybullet_planning', got "
                f"{self.backend!r}"
            )
        if not (self.resolution > 0 and self.max_checks > 0 and 0 < self.speed_scale <= 1):
            raise ValueError("PathPlannerConfig: resolution, max_checks > 0, speed_scale in (0, 1]")
        positive = {"resolution": self.resolution, "range": self.range}
        positive |= {"acceleration": self.acceleration, "control_rate": self.control_rate}
        for name, value in positive.items():
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"PathPlannerConfig: {name} must be finite and > 0, got {value}")


@dataclass(frozen=True)
class PathResult:
    """A planned path, or why there is none.

    Attributes:
        path: (K, 6) waypoints from start to goal, or None.
        reason: "ok", "invalid_start", "invalid_goal" or "no_path".
        checks: configuration checks spent.
        seconds: wall time of planning and smoothing.
    """

    path: np.ndarray | None
    reason: str
    checks: int
    seconds: float

    @property
    def success(self) -> bool:
        return self.path is not None


class _Budget:
    def __init__(self, checker: ArmCollisionChecker, limit: int) -> None:
        self.checker, self.start, self.limit = checker, checker.checks, limit

    def spent(self) -> int:
        return self.checker.checks - self.start

    def over(self) -> bool:
        return self.spent() > self.limit


def _plan_ompl(checker, q0, q1, cfg: PathPlannerConfig, seed: int, budget: _Budget):
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    ou.setLogLevel(ou.LOG_NONE)
    ou.RNG.setSeed(int(seed) % (2**31 - 1) + 1)  # before any of this problem's generators
    arm = checker.arm
    space = ob.RealVectorStateSpace(6)
    bounds = ob.RealVectorBounds(6)
    for i in range(6):
        bounds.setLow(i, float(arm.lower[i]))
        bounds.setHigh(i, float(arm.upper[i]))
    space.setBounds(bounds)
    setup = og.SimpleSetup(space)
    si = setup.getSpaceInformation()

    def values(state) -> np.ndarray:
        return np.array([state[i] for i in range(6)])

    class EdgeValidator(ob.MotionValidator):
        def checkMotion(self, a, b) -> bool:  # noqa: N802 (OMPL's name)
            return checker.segment_valid(values(a), values(b), cfg.resolution)

    setup.setStateValidityChecker(lambda s: checker.valid(values(s)))
    validator = EdgeValidator(si)
    si.setMotionValidator(validator)
    start, goal = si.allocState(), si.allocState()
    for i in range(6):
        start[i], goal[i] = float(q0[i]), float(q1[i])
    setup.setStartAndGoalStates(start, goal)
    planner = og.RRTConnect(si)
    planner.setRange(cfg.range)
    setup.setPlanner(planner)
    setup.solve(ob.PlannerTerminationCondition(budget.over))
    if not setup.haveExactSolutionPath():
        return None
    path = setup.getSolutionPath()
    if cfg.simplify:
        simplifier = og.PathSimplifier(si)
        simplifier.ropeShortcutPath(path)
        simplifier.reduceVertices(path)
    return np.array([values(s) for s in path.getStates()])


def _plan_pybullet_planning(checker, q0, q1, cfg: PathPlannerConfig, seed: int, budget: _Budget):
    import random

    from pybullet_planning.motion_planners.rrt_connect import rrt_connect
    from pybullet_planning.motion_planners.smoothing import smooth_path

    arm = checker.arm
    rng = np.random.default_rng(seed)
    random.seed(int(seed))  # pybullet-planning's own choices (smoothing) use `random`

    def extend(a, b):
        a, b = np.asarray(a), np.asarray(b)
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / cfg.resolution)))
        return [tuple(a + (b - a) * (i / n)) for i in range(1, n + 1)]

    def collision(q) -> bool:
        if budget.over():
            raise TimeoutError
        return not checker.valid(q)

    def sample():
        return tuple(rng.uniform(arm.lower, arm.upper))

    def distance(a, b) -> float:
        return float(np.linalg.norm(np.asarray(a) - np.asarray(b)))

    try:
        # The check budget, not pybullet-planning's default of 20 iterations, ends the search.
        path = rrt_connect(
            tuple(q0), tuple(q1), distance, sample, extend, collision, max_iterations=10**9
        )
        if path is not None and cfg.simplify:
            path = smooth_path(
                path, extend, collision, distance_fn=distance, max_smooth_iterations=50
            )
    except TimeoutError:
        return None
    return None if path is None else np.array(path, dtype=float)


def plan_path(
    checker: ArmCollisionChecker,
    q_start,
    q_goal,
    config: PathPlannerConfig | None = None,
    seed: int = 0,
) -> PathResult:
    """A collision-free joint path from ``q_start`` (6,) to ``q_goal`` (6,) (module docstring).

    Returns:
        ``PathResult``; ``path`` (K, 6) starts at q_start and ends at q_goal, every edge valid
        at ``config.resolution``; None with the reason when the start or goal is in collision
        or the budget ran out.
    """
    cfg = config or PathPlannerConfig()
    t0 = time.perf_counter()
    budget = _Budget(checker, cfg.max_checks)
    q0, q1 = np.asarray(q_start, dtype=float), np.asarray(q_goal, dtype=float)
    for name, q in (("q_start", q0), ("q_goal", q1)):
        if q.shape != (6,) or not np.all(np.isfinite(q)):
            raise ValueError(f"plan_path: {name} must be 6 finite joint angles, got {q.tolist()}")

    def done(path, reason):
        return PathResult(path, reason, budget.spent(), time.perf_counter() - t0)

    if not checker.valid(q0):
        return done(None, "invalid_start")
    if not checker.valid(q1):
        return done(None, "invalid_goal")
    if cfg.direct and checker.segment_valid(q0, q1, cfg.resolution):
        return done(np.stack([q0, q1]), "ok")
    plan = _plan_ompl if cfg.backend == "ompl" else _plan_pybullet_planning
    path = plan(checker, q0, q1, cfg, seed, budget)
    if path is None:
        return done(None, "no_path")
    path[0], path[-1] = q0, q1
    for a, b in zip(path[:-1], path[1:], strict=True):
        if not checker.segment_valid(a, b, cfg.resolution):  # the smoother's result, again
            return done(None, "no_path")
    return done(path, "ok")


@dataclass(frozen=True)
class Trajectory:
    """A time-parameterised joint trajectory.

    Attributes:
        t: (T,) sample times (s), from 0.
        q: (T, 6) positions.
        qd: (T, 6) velocities.
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray

    @property
    def duration(self) -> float:
        return float(self.t[-1])


def _profile(distance: float, v: float, a: float) -> tuple[float, float]:
    """(duration, cruise speed) of a trapezoid over ``distance`` with limits v and a."""
    if distance >= v * v / a:
        return distance / v + v / a, v
    return 2.0 * np.sqrt(distance / a), np.sqrt(distance * a)


def _position(t: float, T: float, v: float, a: float, distance: float) -> tuple[float, float]:
    """Distance travelled and speed at time t of the trapezoid (duration T)."""
    ta = v / a
    if t <= ta:
        return 0.5 * a * t * t, a * t
    if t >= T - ta:
        r = max(T - t, 0.0)
        return distance - 0.5 * a * r * r, a * r
    return 0.5 * a * ta * ta + v * (t - ta), v


def time_parameterise(
    path: np.ndarray, velocity_limits, config: PathPlannerConfig | None = None
) -> Trajectory:
    """Sample the path (K, 6) in time within ``speed_scale`` x ``velocity_limits`` (6,)
    (module docstring); the arm stops at every waypoint."""
    cfg = config or PathPlannerConfig()
    path = np.asarray(path, dtype=float)
    if path.ndim != 2 or path.shape[1] != 6 or len(path) == 0 or not np.all(np.isfinite(path)):
        raise ValueError(f"time_parameterise: path must be finite (K, 6), K >= 1, got {path.shape}")
    limits = np.asarray(velocity_limits, dtype=float)
    if limits.shape != (6,) or not np.all(np.isfinite(limits) & (limits > 0)):
        raise ValueError(f"velocity_limits must be 6 finite numbers > 0, got {limits.tolist()}")
    vmax = cfg.speed_scale * np.asarray(velocity_limits, dtype=float)
    dt = 1.0 / cfg.control_rate
    ts, qs, qds = [0.0], [path[0]], [np.zeros(6)]
    clock = 0.0
    for a, b in zip(path[:-1], path[1:], strict=True):
        dq = b - a
        j = int(np.argmax(np.abs(dq) / vmax))
        D = float(abs(dq[j]))
        if D < 1e-12:
            continue
        T, v = _profile(D, float(vmax[j]), cfg.acceleration)
        n = max(1, int(np.ceil(T / dt)))
        for k in range(1, n + 1):
            s, sd = _position(min(k * dt, T), T, v, cfg.acceleration, D)
            ts.append(clock + k * dt)
            qs.append(a + dq * (s / D))
            qds.append(dq * (sd / D))
        clock += n * dt
    return Trajectory(np.array(ts), np.array(qs), np.array(qds))
