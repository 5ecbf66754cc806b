"""The architecture of the grasp classifier (:class:`GraspNetworkConfig`), saved with a model."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from simulators.grasping.hand.hands import DEFAULT_HAND, get_hand
from simulators.grasping.hand.robotiq import Robotiq3F
from simulators.grasping.prior.paper import PriorConfig

__all__ = ["GraspNetworkConfig"]


@dataclass(frozen=True)
class GraspNetworkConfig:
    """Architecture of :class:`GraspRatioNetwork`.

    Args:
        resolution: N of the TSDF (40).
        channels, kernels: the four Conv3d layers (stride 2 each).
        embedding_features: size of the voxel embedding e(V).
        hidden_features, num_hidden: the head's fully connected layers (2 x 256).
        quaternion_features: ``"outer"`` (10 sign-invariant numbers) or ``"raw"`` (q itself).
        hand_view: points per axis of the lattice in the grasp frame at which the head also
            reads the TSDF (:mod:`simulators.grasping.model.hand_view`; its extent is that of
            the hand's ``Hand.lattice``), or None for no hand view (a model saved without the
            field).
        outcome_input: whether S is also an input of the head's first layer (the module
            docstring); True for a model saved without the field.
        workspace_size: side l of the TSDF cube (m), to scale positions.
        prior: the prior whose position box rescales h.
        hand: the name of the hand the network scores grasps of (its lattice, its prior;
            ``hand.hands``); "robotiq_3f" for a model saved without the field.
    """

    resolution: int = 40
    channels: tuple[int, ...] = (16, 32, 64, 64)
    kernels: tuple[int, ...] = (5, 3, 3, 3)
    embedding_features: int = 128
    hidden_features: int = 256
    num_hidden: int = 2
    quaternion_features: str = "outer"
    hand_view: tuple[int, int, int] | None = Robotiq3F.lattice[0]
    outcome_input: bool = False
    workspace_size: float = 0.30
    prior: PriorConfig = field(default_factory=PriorConfig)
    hand: str = DEFAULT_HAND

    @classmethod
    def for_hand(cls, hand: str, **values) -> GraspNetworkConfig:
        """The architecture for ``hand``: its name and its lattice's points per axis."""
        values.setdefault("hand_view", get_hand(hand).lattice[0])
        return cls(hand=hand, **values)

    def __post_init__(self) -> None:
        get_hand(self.hand)  # an unknown hand is an error here, not at the first hand view
        if self.quaternion_features not in ("outer", "raw"):
            raise ValueError(
                f"quaternion_features must be 'outer' or 'raw', got {self.quaternion_features!r}"
            )
        view = self.hand_view
        if view is not None and (len(view) != 3 or min(view) < 1):
            raise ValueError(f"hand_view must be three point counts >= 1 or None, got {view}")
        if len(self.channels) != len(self.kernels) or not self.channels:
            raise ValueError("channels and kernels must be non-empty and of equal length")

    def to_dict(self) -> dict:
        """Plain-type dictionary (JSON)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> GraspNetworkConfig:
        """Inverse of :meth:`to_dict`."""
        values = dict(values)
        values["channels"] = tuple(values["channels"])
        values["kernels"] = tuple(values["kernels"])
        values["prior"] = PriorConfig.from_dict(values.get("prior", {}))
        view = values.get("hand_view")
        values["hand_view"] = None if view is None else tuple(int(n) for n in view)
        values["outcome_input"] = bool(values.get("outcome_input", True))
        return cls(**values)
