r"""The grasp prior :math:`p(h \mid V)`: the paper's law, its truncation by V, and the term the
planner adds to its objective.

One entry point, :func:`scene_prior`: the prior of a scene's box and surface points, chosen by
``PriorConfig.kind``. ``GraspSimulator.prior(scene)`` and the packed-context form
:class:`ContextGraspPrior` (``context -> Distribution``, the library's conditional-prior
protocol) both call it. Its parts, by module:

- :mod:`~simulators.grasping.prior.paper`: the paper's prior
  :math:`p(h \mid V) = p(x \mid V)\, p(q)`, uniform on the object's box times a 20-mode
  antipodal power-spherical mixture (:func:`grasp_prior`, ``kind="paper"``);
- :mod:`~simulators.grasping.prior.feasible`: that prior truncated to the grasps V does not
  rule out (:class:`FeasibleGraspPrior`, ``kind="feasible"``, the default);
- :mod:`~simulators.grasping.prior.planning`: :class:`PlanningPrior`, the prior term of the
  MAP (:math:`\log p(h \mid V)`) or the MLE (0), :math:`-\infty` off the support, with the
  draws the planner starts from.
"""

from simulators.grasping.prior.feasible import (
    ClearanceConfig,
    FeasibleGraspPrior,
    NoFeasibleGraspError,
)
from simulators.grasping.prior.paper import (
    PRIOR_KINDS,
    ContextGraspPrior,
    PriorConfig,
    grasp_prior,
    object_points_of,
    orientation_prior,
    position_box,
    prior_modes,
    scene_prior,
)
from simulators.grasping.prior.planning import DrawCache, PlanningPrior

__all__ = [
    "scene_prior",
    "PriorConfig",
    "PRIOR_KINDS",
    "ContextGraspPrior",
    "grasp_prior",
    "orientation_prior",
    "position_box",
    "prior_modes",
    "object_points_of",
    "ClearanceConfig",
    "FeasibleGraspPrior",
    "NoFeasibleGraspError",
    "PlanningPrior",
    "DrawCache",
]
