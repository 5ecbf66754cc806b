"""The protocol of a grasp trial: its parameters (``TrialConfig``) and its outcomes.

The trial itself (``trial.GraspTrial``) documents what each parameter does; the reasons are
those of the floating hand, then those the arm adds (``robot``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from simulators.grasping.hand.controller import ControllerConfig

__all__ = ["HAND_REASONS", "REASONS", "Outcome", "TrialConfig"]

#: Outcomes of the floating-hand trial, in the order the trial can end.
HAND_REASONS = ("collision", "no_contact", "slipped", "success")

#: Every outcome reason of the simulator: the hand's, then those of the arm (``robot``):
#: no inverse-kinematics solution, no collision-free path found, the arm touched the scene.
REASONS = (*HAND_REASONS, "unreachable", "no_path", "arm_collision")


@dataclass(frozen=True)
class Outcome:
    """Result of one trial.

    Args:
        success: True if the object was lifted and held.
        reason: one of ``REASONS``.
        steps: physics steps the trial took (0 for a collision or a kinematic no-contact).
    """

    success: bool
    reason: str
    steps: int = 0

    def __bool__(self) -> bool:
        return self.success


@dataclass(frozen=True)
class TrialConfig:
    """Timing and geometry of a trial (SI units; the physics runs at 1 / time_step Hz).

    Args:
        time_step: physics time step (s).
        solver_iterations: Bullet's constraint solver iterations per step.
        pregrasp_distance: pre-grasp offset d back along the approach axis (m).
        contact_tolerance: a gap below this during the approach counts as contact (m).
        table_top: height of the table top in S (m); a pre-grasp with the palm centre below
            it counts as a collision.
        closing_check: decide trials whose closing fingers cannot reach the object as
            "no_contact" by a kinematic check, without physics (``_closing_may_touch``).
        closing_increments: samples of joint_1, joint_2, joint_3 in that check.
        closing_margin: clearance from the object that counts as "may touch" (m).
        close_steps: maximum steps for the fingers to close.
        settle_steps: steps after all fingers are done, before the lift.
        lift_height: rise of the hand along +z of S (m).
        lift_speed: rise speed (m/s).
        hold_time: time held at the top before the success check (s).
        max_slip: largest motion of the object relative to the hand during the hold of a
            success (m); the fingers may still seat the object during the lift.
        min_fingers: fingers that must press on the object at the end of the hold.
        min_normal_force: smallest total normal force of a pressing finger (N).
        check_every: steps between contact checks during the close and the hold.
        constraint_force: maximum force of the hand's fixed constraint (N).
        controller: finger controller parameters.
    """

    time_step: float = 1.0 / 240.0
    solver_iterations: int = 30
    pregrasp_distance: float = 0.20
    contact_tolerance: float = 0.001
    table_top: float = 0.0
    closing_check: bool = True
    closing_increments: tuple[int, int, int] = (12, 8, 6)
    closing_margin: float = 0.01
    close_steps: int = 480
    settle_steps: int = 10
    lift_height: float = 0.10
    lift_speed: float = 0.2
    hold_time: float = 1.0
    max_slip: float = 0.02
    min_fingers: int = 2
    min_normal_force: float = 0.5
    check_every: int = 2
    constraint_force: float = 500.0
    controller: ControllerConfig = field(default_factory=ControllerConfig)

    @property
    def hold_steps(self) -> int:
        """Physics steps of the hold."""
        return int(round(self.hold_time / self.time_step))
