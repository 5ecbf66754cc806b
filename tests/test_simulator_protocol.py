"""The simulator protocol: the toy tasks and the grasp simulator offer it, and ManifoldNRE
simulates, appends and trains from it, with or without contexts."""

import pytest
import torch

from sbi_manifold.distributions import PowerSpherical
from sbi_manifold.inference import ManifoldNRE
from sbi_manifold.manifolds import Sphere
from sbi_manifold.simulator import Simulator, simulate_joint
from simulators.toy import DirectionTask, PoseTask, RotationTask


class ConditionalDirection:
    """theta ~ PS(c, 10) around a context direction c, x ~ PS(theta, 30)."""

    manifold = Sphere(2)
    embedding_net = None

    def prior(self, context):
        return PowerSpherical(context, torch.full(context.shape[:-1], 10.0))

    def sample_contexts(self, num, seed=None):
        g = torch.Generator().manual_seed(seed)
        c = torch.randn(num, 3, generator=g)
        return c / c.norm(dim=-1, keepdim=True)

    def simulate_batch(self, theta, context=None, context_index=None, seed=None):
        assert context is not None and context_index is not None
        return PowerSpherical(theta, torch.full(theta.shape[:-1], 30.0)).sample()


@pytest.mark.parametrize("task", [DirectionTask(), RotationTask(), PoseTask()])
def test_toy_tasks_are_simulators_and_train_from_the_protocol(task):
    assert isinstance(task, Simulator)
    trainer = ManifoldNRE(task)
    assert trainer.manifold is task.manifold and trainer.prior is not None
    theta, x, context = trainer.simulate(300, seed=3).simulations()
    assert theta.shape == (300, task.manifold.D) and x.shape == (300, *task.x_shape)
    assert context is None
    task.manifold.check(theta)
    again = simulate_joint(task, 300, seed=3)
    assert torch.equal(again[0], theta) and torch.equal(again[1], x)  # reproducible
    assert not torch.equal(simulate_joint(task, 300, seed=4)[0], theta)
    trainer.train(max_epochs=1)
    with pytest.raises(ValueError, match="has no context"):
        task.simulate_batch(theta, context=theta)


def test_contexts_are_drawn_once_and_serve_per_context_simulations():
    sim = ConditionalDirection()
    theta, x, context, index = simulate_joint(sim, 10, seed=0, per_context=4)
    assert context.shape == (3, 3) and index.tolist() == [0, 0, 0, 0, 1, 1, 1, 1, 2, 2]
    # each theta was drawn from the prior of its own context: close to it
    assert (torch.sum(theta * context[index], -1) > 0).all()
    trainer = ManifoldNRE(sim).simulate(64, seed=1, per_context=8)
    stored = trainer.stored()
    assert stored.contexts.shape == (8, 3) and stored.grouped
    trainer.train(max_epochs=1, batch_size=16)


def test_a_prior_is_not_a_simulator():
    prior = DirectionTask().prior
    assert not isinstance(prior, Simulator)
    with pytest.raises(ValueError, match="manifold is required"):
        ManifoldNRE(prior)
    with pytest.raises(ValueError, match="simulate needs a simulator"):
        ManifoldNRE(prior, Sphere(2)).simulate(10)
    with pytest.raises(ValueError, match="is not a simulator"):
        simulate_joint(prior, 10)


def test_the_grasp_simulator_offers_the_protocol():
    from simulators.grasping import GraspSimulator

    with GraspSimulator("test") as sim:
        assert isinstance(sim, Simulator) and sim.manifold.D == 7
        contexts = sim.sample_contexts(1, seed=1)
        assert contexts.shape == (1, 40**3 + 10)
        prior = sim.prior(contexts)
        assert prior.batch_shape == (1,) and prior.event_shape == (7,)
        torch.manual_seed(0)
        h = prior.sample((3,))[:, 0]
        x = sim.simulate_batch(h, contexts, torch.zeros(3, dtype=torch.long))
        scene = sim.sample_scene(1_000_000)  # the first scene seed of base seed 1
        expected = [float(o.success) for o in sim.simulate_many(h.double().numpy(), scene)]
        assert x.shape == (3, 1) and x[:, 0].tolist() == expected
        with pytest.raises(ValueError, match="not made by sample_contexts"):
            sim.simulate_batch(h, contexts + 1.0)
        with pytest.raises(ValueError, match="needs its scene"):
            sim.simulate_batch(h)
