"""The protocol of a grasp trial: its parameters (``TrialConfig``) and its outcomes.

The trial itself (``trial.GraspTrial``) documents what each parameter does; the reasons are
those of the floating hand, then those the arm adds (``robot``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from simulators.grasping.hand.controller import ControllerConfig

__all__ = [
    "GRIPS",
    "HAND_REASONS",
    "LIFT_PROFILES",
    "REASONS",
    "TRIAL_PROTOCOL",
    "Hold",
    "Outcome",
    "TrialConfig",
]

#: Revision of the Robotiq 3F's trial code (``trial``, ``approach``, ``controller``): raised
#: whenever a change of that code changes labels; the settings are covered by the digest of
#: ``version.trial_version``. Each hand has its own (``Hand.protocol``).
TRIAL_PROTOCOL = 2

#: How the fingers press once closed (``TrialConfig.grip``).
GRIPS = ("motor", "torque")

#: How the hand rises during the lift (``TrialConfig.lift_profile``).
LIFT_PROFILES = ("constant", "minimum_jerk")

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
class Hold:
    """What the success rule reads at the end of a hold (SI units).

    Args:
        rise: rise of the object's origin along +z of S since before the lift (m).
        slip: displacement of the object's origin in the TCP frame since the hold began (m).
        speed: mean speed of the object's origin in the TCP frame over the last
            ``TrialConfig.rest_window`` of the hold (m/s): 0 for an object at rest in the hand.
        forces: total normal force (N) of each finger on the object.
    """

    rise: float
    slip: float
    speed: float
    forces: dict[str, float]


@dataclass(frozen=True)
class TrialConfig:
    """Timing and geometry of a trial (SI units; the physics runs at 1 / time_step Hz).

    Args:
        time_step: physics time step (s).
        solver_iterations: Bullet's constraint solver iterations per step.
        hold_iterations: the solver iterations during the lift and the hold (None: as
            ``solver_iterations``): the grip of a held object is what needs a converged
            solver, the closing less so.
        pregrasp_distance: pre-grasp offset d back along the approach axis (m).
        contact_tolerance: a gap below this during the approach counts as contact (m).
        table_top: height of the table top in S (m); a pre-grasp with the palm centre below
            it counts as a collision.
        closing_check: decide trials whose closing fingers cannot reach the object as
            "no_contact" by a kinematic check, without physics (``_closing_may_touch``).
        closing_increments: samples of joint_1, joint_2, joint_3 in that check.
        closing_margin: clearance from the object that counts as "may touch" (m).
        close_time: longest time the fingers may take to close (s).
        settle_time: time after all fingers are done, before the lift (s).
        lift_height: rise of the hand along +z of S (m).
        lift_speed: mean rise speed (m/s); the lift lasts lift_height / lift_speed.
        lift_profile: "constant" (the hand starts and stops at lift_speed within one step) or
            "minimum_jerk" (the rise s(t) = H (10 u^3 - 15 u^4 + 6 u^5), u = t / T: zero speed
            and acceleration at both ends, peak acceleration 5.77 H / T^2, as an arm moves).
        hold_time: time held at the top before the success check (s).
        max_slip: largest motion of the object relative to the hand during the hold of a
            success (m); the fingers may still seat the object during the lift.
        max_speed: largest speed of the object in the hand at the end of the hold of a
            success (m/s), measured over the last ``rest_window`` (s) of the hold.
        rest_window: see ``max_speed`` (s).
        min_fingers: fingers that must press on the object at the end of the hold.
        min_normal_force: smallest total normal force of a pressing finger (N).
        check_interval: time between contact checks during the close (s).
        drop_interval: time between the checks during the hold that end it early, once the
            object has left the fingers or slipped by ``max_slip`` (s).
        constraint_force: maximum force of the hand's fixed constraint (N).
        grip: how the fingers press during the lift and the hold: "motor" (the closing's
            velocity motors, saturated at their torques) or "torque" (the same torques as
            joint forces, ``controller.HandController.grip``).
        controller: finger controller parameters.
    """

    time_step: float = 1.0 / 480.0
    solver_iterations: int = 60
    hold_iterations: int | None = None
    pregrasp_distance: float = 0.20
    contact_tolerance: float = 0.001
    table_top: float = 0.0
    closing_check: bool = True
    closing_increments: tuple[int, int, int] = (12, 8, 6)
    closing_margin: float = 0.01
    close_time: float = 2.0
    settle_time: float = 10.0 / 240.0
    lift_height: float = 0.10
    lift_speed: float = 0.2
    lift_profile: str = "minimum_jerk"
    hold_time: float = 1.0
    max_slip: float = 0.02
    max_speed: float = float("inf")
    rest_window: float = 0.25
    min_fingers: int = 2
    min_normal_force: float = 0.5
    check_interval: float = 2.0 / 240.0
    drop_interval: float = 0.1
    constraint_force: float = 500.0
    grip: str = "torque"
    controller: ControllerConfig = field(default_factory=ControllerConfig)

    def __post_init__(self) -> None:
        if self.grip not in GRIPS:
            raise ValueError(f"grip must be one of {GRIPS}, got {self.grip!r}")
        if self.lift_profile not in LIFT_PROFILES:
            raise ValueError(
                f"lift_profile must be one of {LIFT_PROFILES}, got {self.lift_profile!r}"
            )
        if not 0 < self.time_step <= 0.01 or self.solver_iterations < 1:
            raise ValueError(
                f"time_step must be in (0, 0.01] s and solver_iterations >= 1, got "
                f"{self.time_step} and {self.solver_iterations}"
            )

    def held(self, hold: Hold) -> bool:
        """The success rule: at the end of the hold the object (i) has risen by at least
        ``lift_height - max_slip``, (ii) has moved by less than ``max_slip`` in the hand since
        the hold began, (iii) moves in the hand at less than ``max_speed`` (it is at rest:
        the fingers hold it, it is not sliding out slowly) and (iv) is pressed by at least
        ``min_fingers`` fingers with ``min_normal_force`` each."""
        pressing = sum(f >= self.min_normal_force for f in hold.forces.values())
        return (
            hold.rise >= self.lift_height - self.max_slip
            and hold.slip < self.max_slip
            and hold.speed < self.max_speed
            and pressing >= self.min_fingers
        )

    def survives(self, holds: list[Hold]) -> bool:
        """The stress test's verdict on the ``Hold`` after each stage of
        ``GraspTrial.stress_holds``: the success rule holds after the longer hold (the first)
        and upright after the pulls (the last); during each pull the object stays in the hand
        (slip below ``max_slip``, ``min_fingers`` pressing: the rule without its speed
        limit, since a pull of 1 g may slide an object that then rests again)."""
        loose = replace(self, max_speed=float("inf"))
        return (
            self.held(holds[0]) and self.held(holds[-1]) and all(loose.held(h) for h in holds[1:-1])
        )

    def steps(self, seconds: float) -> int:
        """Physics steps in ``seconds`` (at least 1): every duration of the protocol is a time,
        so that refining the time step refines the numerics and nothing else."""
        return max(1, int(round(seconds / self.time_step)))

    @property
    def hold_steps(self) -> int:
        """Physics steps of the hold."""
        return self.steps(self.hold_time)

    @property
    def lift_steps(self) -> int:
        """Physics steps of the lift."""
        return self.steps(self.lift_height / self.lift_speed)

    def lift_fraction(self, i: int) -> float:
        """Share of ``lift_height`` risen after lift step i of ``lift_steps`` (0 to 1)."""
        u = min(1.0, i / self.lift_steps)
        if self.lift_profile == "minimum_jerk":
            return u**3 * (10.0 - 15.0 * u + 6.0 * u * u)
        return u
