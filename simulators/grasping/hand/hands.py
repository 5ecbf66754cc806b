"""The hands by name: a registry a user extends with one call.

``get_hand("robotiq_3f")`` returns the default hand (``robotiq.Robotiq3F``), ``"parallel_jaw"``
the two-jaw gripper of the Franka Hand's dimensions (``parallel_jaw.ParallelJaw``). A new hand
is one module with a ``base.Hand`` subclass and one ``register_hand(MyHand)`` (docs: "Writing
a hand").
"""

from __future__ import annotations

from simulators.grasping.hand.base import Hand
from simulators.grasping.hand.model import HandGeometry
from simulators.grasping.hand.parallel_jaw import ParallelJaw
from simulators.grasping.hand.robotiq import Robotiq3F

__all__ = ["DEFAULT_HAND", "as_hand", "get_hand", "hand_names", "register_hand"]

#: The hand of the paper, and of ``GraspSimulator()``.
DEFAULT_HAND = "robotiq_3f"

_HANDS: dict[str, type[Hand]] = {}


def register_hand(cls: type[Hand]) -> type[Hand]:
    """Register a ``Hand`` subclass under its ``name`` (usable as a class decorator).

    Raises:
        TypeError: ``cls`` is not a ``Hand`` subclass.
        ValueError: another class holds that name already.
    """
    if not (isinstance(cls, type) and issubclass(cls, Hand)):
        raise TypeError(f"register_hand takes a subclass of Hand, got {cls!r}")
    name = getattr(cls, "name", None)
    if not isinstance(name, str) or not name or "/" in name:
        raise ValueError(f"{cls.__name__}.name must be a non-empty name without '/', got {name!r}")
    if _HANDS.get(name, cls) is not cls:
        raise ValueError(f"a hand named {name!r} is registered already ({_HANDS[name].__name__})")
    _HANDS[name] = cls
    return cls


def hand_names() -> list[str]:
    """The registered hands' names, sorted."""
    return sorted(_HANDS)


def get_hand(name: str = DEFAULT_HAND) -> Hand:
    """The hand registered as ``name``, with its default dimensions.

    Raises:
        ValueError: no hand of that name; the message lists the known ones.
    """
    if name not in _HANDS:
        raise ValueError(f"unknown hand {name!r}: the known hands are {', '.join(hand_names())}")
    return _HANDS[name]()


def as_hand(hand: Hand | str | HandGeometry | None = None) -> Hand:
    """A ``Hand`` from a hand, a registered name, the Robotiq's ``HandGeometry`` (that hand
    with those dimensions) or None (the default hand)."""
    if hand is None:
        return get_hand(DEFAULT_HAND)
    if isinstance(hand, Hand):
        return hand
    if isinstance(hand, str):
        return get_hand(hand)
    if isinstance(hand, HandGeometry):
        return Robotiq3F(hand)
    raise TypeError(f"a hand is a Hand, a hand's name or None, got {type(hand).__name__}")


register_hand(Robotiq3F)
register_hand(ParallelJaw)
