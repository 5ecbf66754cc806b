"""Forward models for the library: each offers the simulator protocol of
:class:`sbi_manifold.simulator.Simulator` (``manifold``, ``prior``, ``sample_contexts``,
``simulate_batch``, optionally ``embedding_net``), so ``ManifoldNRE(simulator)`` trains on it.

- :mod:`simulators.toy`: tasks with closed-form posteriors (a direction, a rotation, a pose);
- :mod:`simulators.grasping`: the grasp forward model of Marlier, Bruels and Louppe (2023),
  whose prior is conditioned on the scene's TSDF.
"""

from sbi_manifold.simulator import Simulator

__all__ = ["Simulator"]
