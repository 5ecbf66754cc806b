"""Holding on after a trial: the stress test of a success.

A success of the trial (``trial`` module docstring) is held for 1 s. The stress test asks
more of it: 2 s more of holding, then 1 g sideways for 0.5 s in each of 4 horizontal
directions, judged by the trial's own success rule (``TrialConfig.survives``), not by "some
finger still touches the object". ``StressTest`` is mixed into ``trial.GraspTrial``, which
provides the client, the controller, the configuration and ``measure_hold``.
"""

from __future__ import annotations

import pybullet as pb

from simulators.grasping.hand.protocol import Hold

__all__ = ["StressTest"]


class StressTest:
    """Holding on after a trial that ended held (``GraspTrial.run(..., park=False)``)."""

    def hold_on(self, seconds: float, gravity=(0.0, 0.0, -9.81)) -> Hold:
        """Keep holding after a trial that ended held (``run(..., park=False)``) for
        ``seconds`` under ``gravity`` (m/s^2, S frame), then measure the ``Hold`` (its speed
        over the last ``rest_window`` of that time). For stress tests of successes."""
        cfg = self.config
        c = self.client
        n = cfg.steps(seconds)
        pb.setGravity(*gravity, physicsClientId=c)
        try:
            for i in range(1, n + 1):
                if i == n - min(n, cfg.steps(cfg.rest_window)) + 1 or i == 1:
                    self._window_start = (self.object_in_hand(), i)
                if cfg.grip == "torque":
                    self.controller.apply_grip()
                pb.stepSimulation(physicsClientId=c)
        finally:
            pb.setGravity(0.0, 0.0, -9.81, physicsClientId=c)
        return self.measure_hold(n + 1 - self._window_start[1])

    def stress_holds(self, more: float = 2.0, pull: float = 0.5) -> list[Hold]:
        """After a trial that ended held (``run(..., park=False)``): hold ``more`` s longer,
        then pull with 1 g sideways (gravity (+-g, 0, -g), then (0, +-g, -g)) for ``pull`` s
        in each of the 4 directions, then ``rest_window`` upright. The ``Hold`` after each
        of these 6 stages (``TrialConfig.survives`` judges them)."""
        g = 9.81
        holds = [self.hold_on(more)]
        for gx, gy in ((g, 0.0), (-g, 0.0), (0.0, g), (0.0, -g)):
            holds.append(self.hold_on(pull, (gx, gy, -g)))
        holds.append(self.hold_on(self.config.rest_window))
        return holds

    def stress(self) -> bool:
        """Does the grasp just held still meet the success rule after 2 s more and 1 g
        sideways in 4 directions (``stress_holds``, ``TrialConfig.survives``)?"""
        return self.config.survives(self.stress_holds())
