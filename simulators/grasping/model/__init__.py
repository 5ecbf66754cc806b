r"""The learned part of the grasp model: the classifier :math:`d_\phi` as a ratio estimator of
:math:`\log r(S \mid h, V)`, what it reads, and how it is trained.

By module:

- :mod:`~simulators.grasping.model.network`: the network (voxel encoder, head) and its config;
- :mod:`~simulators.grasping.model.hand_view`: the TSDF read at a lattice in the grasp frame;
- :mod:`~simulators.grasping.model.files`: a trained model's folder (save, load, the shipped one);
- :mod:`~simulators.grasping.model.batches`: whole scenes as tensors, quarter turns, negatives;
- :mod:`~simulators.grasping.model.options`, :mod:`~simulators.grasping.model.steps`,
  :mod:`~simulators.grasping.model.training`: the options, one step's loss, the loop;
- :mod:`~simulators.grasping.model.card`: the model card written beside the weights.
"""

from simulators.grasping.model.files import load_model, pretrained_model_path, save_model
from simulators.grasping.model.network import GraspNetworkConfig, GraspRatioNetwork

__all__ = [
    "GraspNetworkConfig",
    "GraspRatioNetwork",
    "load_model",
    "save_model",
    "pretrained_model_path",
]
