r"""The sizes of object a hand can hold, and those a model trained for it has seen.

Two numbers decide what to do with a user's object (:mod:`simulators.grasping.world.objects`):

- :func:`open_width`: the gap between the inner faces of the open fingertips, measured on the
  hand's own collision boxes. An object whose *shortest* side exceeds it fits between the
  fingers in no orientation: no grasp can hold it.
- :data:`TRAINED_OBJECT_SIZES`: the range the procedural object sets are fitted to, so the
  sizes a model trained on them has seen. An object outside it can be grasped, but the model
  extrapolates there.
"""

from __future__ import annotations

import functools

import numpy as np

from simulators.grasping.hand.base import Hand, ObjectSizes
from simulators.grasping.hand.clearance import open_hand_boxes

__all__ = ["ObjectSizes", "TRAINED_OBJECT_SIZES", "open_width"]


#: The sizes the procedural object sets are fitted to (``world.bodies.fit_to_hand``), and so
#: the sizes a model trained on them has seen: objects the open hand spans with room to spare.
TRAINED_OBJECT_SIZES = ObjectSizes()


@functools.lru_cache(maxsize=8)
def open_width(hand: Hand, tip: float = 0.01) -> float:
    """The gap (m) between the inner faces of the open fingertips along the closing axis x.

    The fingertip boxes are those of the open hand (``clearance.open_hand_boxes``) whose far
    end lies within ``tip`` of the TCP plane (the TCP is at the open fingertips); each side's
    inner face is the corner of its tip end nearest the axis: 0.168 m for the Robotiq 3F, 0.08 m
    for the parallel jaw.
    """
    boxes = open_hand_boxes(hand)
    corners = boxes.corners().reshape(len(boxes.centres), 8, 3)
    inner = {1: [], -1: []}
    for box in corners:
        if box[:, 2].max() < -tip:
            continue  # a proximal phalanx or the palm
        end = box[np.argsort(box[:, 2])[-4:]]  # the four corners of the tip end
        side = 1 if end[:, 0].mean() > 0 else -1
        inner[side].append(np.abs(end[:, 0]).min())
    if not inner[1] or not inner[-1]:
        raise ValueError("the open hand has no fingertip on both sides of its closing axis")
    return float(min(inner[1]) + min(inner[-1]))
