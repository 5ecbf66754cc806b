r"""What a simulator offers the library: the protocol :class:`Simulator`, and the joint draws
:func:`simulate_joint` that ``ManifoldNRE.simulate`` appends.

A simulator describes the generative model

.. math::

    c \sim p(c), \qquad \theta \sim p(\theta \mid c), \qquad x \sim p(x \mid \theta, c),

with :math:`\theta` on a manifold and an optional context :math:`c` (an observed part of the
problem that the prior depends on, such as the TSDF of a grasping scene; absent for most
problems, where :math:`p(\theta \mid c) = p(\theta)`). It offers four things:

- ``manifold``: the parameter manifold (points of shape ``(D,)``);
- ``prior``: a ``Distribution`` with event shape ``(D,)``, or a conditional prior, a callable
  ``context (U, *C) -> Distribution`` with batch shape ``(U,)`` (the library's two kinds of
  prior, as :class:`~sbi_manifold.inference.ManifoldNRE` takes them);
- ``sample_contexts(num, seed)``: ``num`` contexts ``(num, *C)``, or ``None`` for a simulator
  without one;
- ``simulate_batch(theta, context=None, context_index=None, seed=None)``: observations
  ``(N, *X)`` for parameters ``(N, D)``, with one context per row or, with ``context_index``
  ``(N,)``, a table of contexts ``(U, *C)`` (the layout of ``append_simulations``);

and, optionally, ``embedding_net``: a module that maps observations to features, used as the
default network's embedding of x (None or absent: the observation as it is).

Nothing here is a base class: any object with these members is a simulator
(``isinstance(obj, Simulator)`` checks that they are there).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, runtime_checkable

import torch
from torch import Tensor
from torch.distributions import Distribution

from sbi_manifold.manifolds import Manifold

__all__ = ["Simulator", "simulate_joint"]


@runtime_checkable
class Simulator(Protocol):
    """The members a simulator offers the library (module docstring)."""

    manifold: Manifold
    prior: Distribution | Callable[[Tensor], Distribution]

    def sample_contexts(self, num: int, seed: int | None = None) -> Tensor | None:
        """``num`` contexts ``(num, *C)`` drawn from p(c) with ``seed``, or None."""

    def simulate_batch(
        self,
        theta: Tensor,
        context: Tensor | None = None,
        context_index: Tensor | None = None,
        seed: int | None = None,
    ) -> Tensor:
        """Observations ``(N, *X)`` of the parameters ``theta (N, D)``."""


def simulate_joint(
    simulator: Simulator, num_simulations: int, seed: int = 0, per_context: int = 1
) -> tuple[Tensor, Tensor, Tensor | None, Tensor | None]:
    r"""``num_simulations`` draws of the joint
    :math:`p(c)\, p(\theta \mid c)\, p(x \mid \theta, c)`.

    Without contexts, :math:`\theta_i \sim p(\theta)` and :math:`x_i \sim p(x \mid \theta_i)`.
    With them, :math:`U = \lceil N / K \rceil` contexts are drawn and :math:`K` =
    ``per_context`` parameters from :math:`p(\theta \mid c_u)` for each (the first ``N`` rows
    are kept), so that a context that is expensive to make (a scene) serves several
    simulations. Reproducible: the same ``seed`` gives the same draws.

    Returns:
        ``(theta (N, D), x (N, *X), context, context_index)``: ``context`` the table
        ``(U, *C)`` and ``context_index (N,)`` its row for each simulation, or both None.

    Raises:
        ValueError: a count below 1, or a simulator whose outputs have the wrong shape.
    """
    if num_simulations < 1 or per_context < 1:
        raise ValueError(
            f"num_simulations and per_context must be >= 1, got {num_simulations} and {per_context}"
        )
    if not isinstance(simulator, Simulator):
        raise ValueError(
            f"{type(simulator).__name__} is not a simulator: it needs manifold, prior, "
            "sample_contexts and simulate_batch (sbi_manifold.simulator.Simulator)"
        )
    generator_state = torch.random.get_rng_state()
    torch.manual_seed(seed)
    try:
        num_contexts = -(-num_simulations // per_context)
        contexts = simulator.sample_contexts(num_contexts, seed)
        if contexts is None:
            theta = simulator.prior.sample((num_simulations,))
            index = None
        else:
            if len(contexts) != num_contexts:
                raise ValueError(
                    f"sample_contexts({num_contexts}) returned {len(contexts)} contexts"
                )
            draws = simulator.prior(contexts).sample((per_context,))  # (K, U, D)
            theta = draws.transpose(0, 1).reshape(-1, draws.shape[-1])[:num_simulations]
            index = torch.arange(num_contexts).repeat_interleave(per_context)[:num_simulations]
        x = simulator.simulate_batch(theta, contexts, index, seed=seed)
    finally:
        torch.random.set_rng_state(generator_state)
    if len(x) != len(theta):
        raise ValueError(f"simulate_batch returned {len(x)} observations for {len(theta)} rows")
    return theta, x, contexts, index
