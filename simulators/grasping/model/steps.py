r"""What one training step of the grasp ensemble computes: a batch of whole scenes with its
negatives, and the classifier's loss on it (:mod:`simulators.grasping.model.training` runs
the loop).

For the :math:`U` scenes of a batch, the positives are the simulated tuples :math:`(S_{jk},
h_{jk}, V_j)` and the negatives :math:`(S_{jl}, h_{jk}, V_j)`, :math:`l \ne k`, the outcome of
another trial of the same scene (:func:`~simulators.grasping.model.batches.scene_negatives`),
or both outcomes weighted by their frequencies among the scene's other trials
(:func:`expected_negatives`). :func:`batch_loss` embeds each TSDF once and evaluates the head
on the :math:`(1 + K) \times U \times M` pairs.
"""

from __future__ import annotations

import dataclasses
from concurrent.futures import ThreadPoolExecutor

import torch
from torch import Tensor

from sbi_manifold.rotations import quaternion_multiply, rotation_vector_to_quaternion
from simulators.grasping.model.batches import SceneTensors, scene_negatives, training_batch
from simulators.grasping.model.options import TrainOptions

__all__ = [
    "batch_loss",
    "expected_negatives",
    "prepare_batch",
    "prefetched_batches",
    "with_views",
    "validation_loss",
]


def _perturb(h: Tensor, options: TrainOptions) -> Tensor:
    """h with Gaussian position noise and a random rotation of angle ~ N(0, sigma) applied."""
    if options.position_noise == 0 and options.orientation_noise == 0:
        return h
    pos = h[..., :3] + options.position_noise * torch.randn_like(h[..., :3])
    dq = rotation_vector_to_quaternion(options.orientation_noise * torch.randn_like(h[..., :3]))
    q = quaternion_multiply(dq, h[..., 3:])
    return torch.cat([pos, q / q.norm(dim=-1, keepdim=True)], dim=-1)


def batch_loss(
    net,
    loss_fn,
    batch: SceneTensors,
    contexts: Tensor,
    negatives: Tensor,
    device,
    weights: Tensor | None = None,
) -> Tensor:
    """Loss of the ``U x M`` positives of ``batch`` (packed ``contexts (U, C)``) against the
    negative outcomes ``negatives (K, U, M, 1)``, weighted by ``weights (K, U, M)`` if given
    (module docstring)."""
    contexts = contexts.to(device, non_blocking=True)
    outcome = torch.cat([batch.success[None, ..., None], negatives]).to(device)  # (1 + K, U, M, 1)
    emb = net.embed(outcome, contexts[:, None])  # (1 + K, U, M, E): the CNN runs once per scene
    grasps = batch.grasps.to(device)
    if batch.views is None:  # (any RatioEstimator, an ensemble too)
        log_r = net.log_ratio_from_embedding(grasps, emb)  # (1 + K, U, M)
    else:
        log_r = net.log_ratio_from_embedding(grasps, emb, views=batch.views.to(device))
    k = len(negatives)
    if weights is not None:
        weights = weights.to(device).reshape(k, -1)
    return loss_fn(log_r[0].reshape(-1), log_r[1:].reshape(k, -1), weights)


def expected_negatives(success: Tensor) -> tuple[Tensor, Tensor]:
    """Both outcomes as negatives ``(2, U, M, 1)`` (0, then 1) and their weights ``(2, U, M)``,
    the outcomes' frequencies among each grasp's ``M - 1`` other trials of its scene (``success
    (U, M)``, 0/1)."""
    u, m = success.shape
    if m < 2:
        raise ValueError(f"expected negatives need at least 2 grasps per scene, got {m}")
    w1 = (success.sum(1, keepdim=True) - success) / (m - 1)
    outcomes = torch.stack([torch.zeros(u, m, 1), torch.ones(u, m, 1)])
    return outcomes, torch.stack([1.0 - w1, w1])


def prepare_batch(scenes: SceneTensors, index: Tensor, turns: Tensor | None, options: TrainOptions):
    """One training batch of the scenes ``index`` turned by ``turns`` quarter turns:
    ``(batch, contexts (U, C), negatives (K, U, M, 1), weights (K, U, M) or None)``, the
    grasps perturbed by the options' noise and the negatives drawn (or expected) as
    ``options.negatives`` says."""
    batch, contexts = training_batch(scenes, index, turns)
    weights = None
    if options.negatives == "expected":
        negatives, weights = expected_negatives(batch.success)
    else:
        negatives = scene_negatives(batch.success[..., None])
    batch.grasps = _perturb(batch.grasps, options)
    return batch, contexts, negatives, weights


def prefetched_batches(scenes: SceneTensors, order: Tensor, turns: Tensor | None, options):
    """The epoch's batches, each prepared in a worker thread while the previous one trains (the
    gathering, turning and packing took 9 ms of a 140 ms step on one core). The batches use
    torch's random stream in their order and the training step does not use it, so the
    result is that of preparing them in line."""
    size = options.scenes_per_batch
    starts = list(range(0, len(order), size))

    def prepare(b: int):
        batch_turns = None if turns is None else turns[b : b + size]
        return prepare_batch(scenes, order[b : b + size], batch_turns, options)

    with ThreadPoolExecutor(max_workers=1) as pool:
        future = pool.submit(prepare, starts[0])
        for i in range(len(starts)):
            batch = future.result()
            if i + 1 < len(starts):
                future = pool.submit(prepare, starts[i + 1])
            yield batch


def with_views(scenes: SceneTensors, net, options: TrainOptions, device, chunk=32):
    """``scenes`` with the hand view of every grasp read once (``SceneTensors.views``), where
    the network has a hand view and the grasps are not perturbed (noise moves the grasps at
    every step, so their views are read then)."""
    if not getattr(net.config, "hand_view", None) or scenes.views is not None:
        return scenes
    if options.position_noise or options.orientation_noise:
        return scenes
    parts = []
    with torch.no_grad():
        for b in range(0, len(scenes), chunk):
            idx = torch.arange(b, min(b + chunk, len(scenes)))
            grids, grasps = scenes.grid[idx].to(device), scenes.grasps[idx].to(device)
            parts.append(net.views(grids, grasps).cpu())
    return dataclasses.replace(scenes, views=torch.cat(parts))


def validation_loss(net, loss_fn, val: SceneTensors, negatives: Tensor, device, chunk=32) -> float:
    """Mean loss of ``net`` on the scenes ``val`` against fixed negative outcomes ``negatives
    (K, U, M, 1)``, in chunks of ``chunk`` scenes weighted by their size (no gradient)."""
    net.eval()
    total = 0.0
    with torch.no_grad():
        for b in range(0, len(val), chunk):
            idx = torch.arange(b, min(b + chunk, len(val)))
            part = val.take(idx)
            loss = batch_loss(net, loss_fn, part, part.contexts(), negatives[:, idx], device)
            total += float(loss) * len(idx)
    return total / len(val)
