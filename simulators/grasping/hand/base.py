r"""The hand interface: what the trial, the prior, the network, the arm and the pictures ask of
a hand, and nothing else.

A hand is one class (a frozen dataclass, so that it is hashable and its caches key on it) that
holds

- its **model**: a URDF written by code from published dimensions (``urdf``), whose base link
  has the axes of the TCP frame E (``frames``: z the approach axis, x the closing axis), with
  the TCP at ``tcp_offset`` in the base link's frame and the mounting face, which the UR5's
  coupling holds, ``mount_depth`` behind the base link's origin along -z;
- its **closing controller** (``controller``, a :class:`HandControl`): how the fingers open,
  close with the latent torque tau, report being done, and press during the lift;
- its **clearance geometry**: the joint angles of the open hand (``open_joint_angles``), in
  which its collision boxes are read (``clearance.open_hand_boxes``) and swept by the
  feasibility check of the prior;
- the **prior's modes** (``prior_modes``): unit quaternions nu_i of the orientation mixture
  p(q) = (1/M) sum_i [PS(q; nu_i, kappa) + PS(q; -nu_i, kappa)] / 2;
- the **hand-view lattice** (``lattice``): points per axis and the box they span in E;
- the **sizes it can hold** (``object_sizes``), which third-party objects are fitted to;
- its **names**: ``name`` (the registry's key and the trial version's prefix), ``fingers``
  (the keys of ``Hold.forces``) and its links (``link_names``), which the arm and the pictures
  tell apart from the arm's own.

The trial version of a hand's trial is "<name>/<protocol>-<digest>", the digest over
``trial_settings(config)`` and ``digest_content()`` (``version.trial_version``).
"""

from __future__ import annotations

import re
from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass
from typing import Any, ClassVar, Protocol

import numpy as np

from simulators.grasping.hand.urdf import cached_urdf

__all__ = ["Hand", "HandControl", "Lattice", "ObjectSizes"]

#: A hand-view lattice: (points per axis (3,), low corner (3,), high corner (3,)), in E (m).
Lattice = tuple[tuple[int, int, int], tuple[float, float, float], tuple[float, float, float]]


@dataclass(frozen=True)
class ObjectSizes:
    """A range of object sizes, by the sides of the object's bounding box (m).

    Args:
        longest: smallest and largest longest side.
        shortest_max: largest shortest side.
    """

    longest: tuple[float, float] = (0.03, 0.12)
    shortest_max: float = 0.09

    def contains(self, extents) -> bool:
        """Whether a box of sides ``extents`` (3,) lies in the range."""
        ext = np.asarray(extents, dtype=float)
        lo, hi = self.longest
        return bool(lo <= ext.max() <= hi and ext.min() <= self.shortest_max)

    def describe(self) -> str:
        """The range in words, in centimetres."""
        lo, hi = (100 * v for v in self.longest)
        return f"longest side {lo:g} to {hi:g} cm, shortest at most {100 * self.shortest_max:g} cm"


class HandControl(Protocol):
    """The closing controller of one loaded hand body, driven by ``trial.GraspTrial``.

    Attributes:
        finger_of_link: link index -> finger name, for every link whose contact with the
            object counts as that finger's (``Hold.forces``).
    """

    finger_of_link: dict[int, str]

    def open_angles(self) -> dict[int, float]:
        """Joint index -> angle (rad) or position (m) of the open hand."""

    def reset_open(self) -> None:
        """Teleport the fingers open and hold them there (no stepping)."""

    def start_closing(self, tau: float) -> None:
        """Start closing with the latent final torque ``tau`` (35 to 40)."""

    def update(self, touching_links: set[int], steps: int) -> None:
        """Advance the closing: ``touching_links`` touch the object; ``steps`` since the last
        call."""

    @property
    def done(self) -> bool:
        """The fingers have closed (blocked by the object, stalled or at their limits)."""

    @property
    def missed(self) -> bool:
        """The fingers closed on nothing: the object is out of their reach."""

    def grip(self) -> None:
        """Switch to the hold: constant joint forces, applied by :meth:`apply_grip`."""

    def apply_grip(self) -> None:
        """Apply the grip's joint forces for the next step (Bullet clears them every step)."""

    def closing_poses(self, increments: tuple[int, ...]) -> list[list[tuple[int, float]]] | None:
        """The kinematic replay of a closing in free space: a list of poses, each a list of
        (joint, value) to teleport, in order; None when no replay is valid (the trial then
        steps the physics)."""

    def joint_angles(self) -> np.ndarray:
        """Current values of the hand's moving joints, shape (J,), in joint-index order."""


class Hand(ABC):
    """One hand (module docstring). Subclasses are frozen dataclasses with a ``geometry``
    field of dimensions, and set the class attributes below."""

    #: the registry's key and the trial version's prefix
    name: ClassVar[str]
    #: revision of the hand's trial code: raised when a change of code changes labels
    protocol: ClassVar[int]
    #: finger names, the keys of ``Hold.forces``
    fingers: ClassVar[tuple[str, ...]]
    #: the URDF's base link
    base_link: ClassVar[str]
    #: the hand-view lattice in E
    lattice: ClassVar[Lattice]
    #: the sizes of object the hand holds (third-party objects are fitted to them)
    object_sizes: ClassVar[ObjectSizes]
    #: how far the fingertips reach beyond the TCP along the approach (m)
    tip_reach: ClassVar[float] = 0.0
    #: the numerics of the hand's default trial: (time step (s), solver iterations), chosen
    #: by its convergence study (``benchmarks/trial_convergence.py --hand``); None: those of
    #: ``protocol.TrialConfig()``
    trial_numerics: ClassVar[tuple[float, int] | None] = None

    geometry: Any

    # ------------------------------------------------------------------ model
    @abstractmethod
    def urdf(self) -> str:
        """The hand's URDF text (base link ``base_link``, axes of E)."""

    def urdf_path(self, directory: str | None = None) -> str:
        """Write the URDF once (``urdf.cached_urdf``) and return its path."""
        return cached_urdf(self.urdf(), self.name, directory)

    @property
    @abstractmethod
    def tcp_offset(self) -> np.ndarray:
        """The TCP in the base link's frame, shape (3,) (m), on its +z axis."""

    @property
    @abstractmethod
    def mount_depth(self) -> float:
        """Distance (m) from the base link's origin back along -z to the mounting face."""

    @property
    def friction(self) -> float:
        """Lateral friction of the hand's links (Bullet multiplies it with the object's)."""
        return float(getattr(self.geometry, "finger_friction", 1.0))

    def link_names(self) -> tuple[str, ...]:
        """Names of the URDF's links, base link first."""
        return tuple(re.findall(r'<link name="([^"]+)"', self.urdf()))

    def joint_names(self) -> tuple[str, ...]:
        """Names of the URDF's moving (non-fixed) joints, in file order."""
        joints = re.findall(r'<joint name="([^"]+)" type="([^"]+)"', self.urdf())
        return tuple(n for n, kind in joints if kind != "fixed")

    # ------------------------------------------------------------- behaviour
    @abstractmethod
    def controller(self, client: int, body: int, config=None) -> HandControl:
        """The closing controller of the loaded ``body`` under the trial ``config``
        (``protocol.TrialConfig``; None: the defaults at 240 Hz)."""

    @abstractmethod
    def open_joint_angles(self) -> dict[str, float]:
        """Joint name -> value of the open hand whose boxes the feasibility check sweeps."""

    @abstractmethod
    def prior_modes(self) -> np.ndarray:
        """The modes nu_i of the orientation prior, unit quaternions (w, x, y, z), (M, 4)."""

    def default_trial(self):
        """The trial that labels this hand's grasps unless another is given:
        ``protocol.TrialConfig()`` at the hand's ``trial_numerics``."""
        from simulators.grasping.hand.protocol import TrialConfig

        if self.trial_numerics is None:
            return TrialConfig()
        time_step, iterations = self.trial_numerics
        return TrialConfig(time_step=time_step, solver_iterations=iterations)

    # ----------------------------------------------------------------- identity
    def trial_settings(self, config) -> dict:
        """The fields of the trial ``config`` that its labels depend on with this hand."""
        return asdict(config)

    def digest_content(self) -> dict:
        """What of the hand its trial version digests: its dimensions and its URDF."""
        return {"hand": asdict(self.geometry), "urdf": self.urdf()}
