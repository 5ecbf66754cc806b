r"""Posterior sampling that stays on the manifold: SIR and batched Riemannian MCMC.

**Sampling-importance-resampling** from the prior: draw :math:`\theta_j \sim p(\theta)`,
:math:`j = 1..M`, weight them by :math:`w_j \propto \hat r(\theta_j, x)` (the posterior over the
prior is the ratio) and resample with replacement. The effective sample size
:math:`(\sum w)^2 / \sum w^2` says how many distinct draws the weights support.

**Geodesic random-walk Metropolis** (``method="rw"``): in every factor, a tangent Gaussian
:math:`v = \sigma_i s\, P_\theta \xi`, :math:`\xi \sim \mathcal{N}(0, I)` (the projection of an
isotropic Gaussian is isotropic in the tangent space), moved along the geodesic,
:math:`\theta' = \exp_\theta(v)`. On :math:`\mathbb{R}^n` and on spheres (isotropic, homogeneous)
the density of :math:`\theta'` with respect to the Riemannian volume depends only on
:math:`d(\theta, \theta')`, so the proposal is symmetric and the acceptance probability is
:math:`\min(1, \pi(\theta') / \pi(\theta))`, with :math:`\pi` the posterior density with respect
to that volume (the convention of the manifold distributions).

**Riemannian MALA** (``method="mala"``): :math:`v = \tfrac{h_i}{2} \operatorname{grad}_i \log
\pi(\theta) + \sqrt{h_i}\, P_\theta \xi`, :math:`h_i = (\sigma_i s)^2`. The proposal density is
taken as :math:`\propto \exp(-\|\log_\theta \theta' - \tfrac{h}{2} \operatorname{grad}\|^2 /
(2h))`; the volume factor of the exponential map depends only on :math:`d(\theta, \theta')` and
cancels in the Metropolis-Hastings ratio; other geodesics from :math:`\theta` to :math:`\theta'`
(longer than :math:`\pi`) are ignored, which is negligible at the step sizes reached.

Chains run in one batch. During warm-up one scale :math:`s` per chain follows a Robbins-Monro
rule on :math:`\log s` towards a target acceptance rate (0.3 for RW, 0.574 for MALA); the
relative step sizes :math:`\sigma_i` of the factors come from the spread of the initial points.

Speed (``benchmarks/map_speed.py --quick``, 1000 samples on the direction task, one thread, CPU
time): with a 128x2 ratio network, SIR (the posterior's default sampler) takes 0.08 s. The
random walk at the posterior's MCMC defaults, 100 chains started from SIR draws, 100 warm-up
steps and thin 3 (130 steps), takes 0.06 s; chains started that close to the posterior need
little burn-in, and these settings match the exact posteriors within the error of as many
independent draws (``tests/test_mcmc.py``). The former defaults, 50 chains, 300 warm-up steps
and thin 5 (400 steps), took 0.13 s, most of it the network's forward pass. A step costs about
25 tensor operations besides the density: the proposal scale is fixed after warm-up, kept
states are not copied, and no Python number enters a tensor operation.
"""

from __future__ import annotations

import math
import numbers
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import torch
from torch import Tensor

from sbi_manifold.manifolds import Euclidean, Manifold, Quaternion, factor_row, geometry

__all__ = ["MCMCResult", "SIRResult", "sir", "metropolis", "initial_step_sizes"]


@dataclass
class SIRResult:
    """Outcome of :func:`sir`: samples (n, D), the effective sample size of the weights, and M."""

    samples: Tensor
    ess: float
    num_proposals: int


@dataclass
class MCMCResult:
    """Outcome of :func:`metropolis`.

    Attributes:
        samples: (n, D), the kept states of all chains after warm-up and thinning.
        acceptance_rate: per-chain acceptance rate after warm-up, shape (C,).
        step_size: per-chain final scale s, shape (C,).
        factor_step_sizes: the relative step size sigma_i of each factor.
        chains: the kept states per chain, (num_kept, C, D).
    """

    samples: Tensor
    acceptance_rate: Tensor
    step_size: Tensor
    factor_step_sizes: list[float] = field(default_factory=list)
    chains: Tensor | None = None

    def summary(self) -> str:
        """One line: mean (min, max) acceptance rate over chains."""
        a = self.acceptance_rate
        return (
            f"acceptance rate {float(a.mean()):.3f} (min {float(a.min()):.3f}, "
            f"max {float(a.max()):.3f}) over {a.numel()} chains"
        )


def sir(
    log_weight: Callable[[Tensor], Tensor],
    proposals: Tensor,
    num_samples: int,
    generator: torch.Generator | None = None,
) -> SIRResult:
    """Sampling-importance-resampling.

    Args:
        log_weight: maps proposals (M, D) to log weights (M,), e.g. log r for prior proposals.
        proposals: draws from the proposal, shape (M, D).
        num_samples: number n of resampled points.
        generator: torch generator for the resampling.

    Returns:
        :class:`SIRResult` with samples of shape (n, D).
    """
    if isinstance(num_samples, bool) or not isinstance(num_samples, numbers.Integral):
        raise ValueError(f"num_samples must be an int >= 1, got {num_samples!r}")
    num_samples = int(num_samples)
    if num_samples < 1:
        raise ValueError(f"num_samples must be an int >= 1, got {num_samples}")
    with torch.no_grad():
        logw = torch.cat([log_weight(p) for p in torch.split(proposals, 8192)])
    logw = torch.where(torch.isnan(logw), torch.full_like(logw, float("-inf")), logw)
    if not torch.isfinite(logw).any():
        raise ValueError("every proposal has weight 0 (log weight -inf or NaN)")
    w = torch.softmax(logw.double(), 0)
    ess = float(1.0 / (w * w).sum())
    idx = torch.multinomial(w, num_samples, replacement=True, generator=generator)
    return SIRResult(proposals[idx], ess, proposals.shape[0])


def initial_step_sizes(manifold: Manifold, points: Tensor, min_size: float = 1e-3) -> list[float]:
    """Relative proposal scale per factor from the spread of points (C, D).

    For each factor: 2.38 / sqrt(d) times the root mean per-coordinate standard deviation
    (quaternions are first aligned to one sign), with d the manifold's intrinsic dimension;
    sphere factors are capped at 1 radian.
    """
    dim = sum(f.D - (0 if isinstance(f, Euclidean) else 1) for f in manifold.factors)
    sizes = []
    for f, part in zip(manifold.factors, manifold.split(points), strict=True):
        if isinstance(f, Quaternion):
            part = torch.where((part @ part[0]).unsqueeze(-1) < 0, -part, part)
        spread = float(part.std(0).pow(2).mean().sqrt()) if part.shape[0] > 1 else 0.0
        size = 2.38 / math.sqrt(dim) * spread
        if not isinstance(f, Euclidean):
            size = min(size, 1.0)
        sizes.append(max(size, min_size) if math.isfinite(size) else 0.1)
    return sizes


def _sphere_logmap(manifold: Manifold, x: Tensor, y: Tensor) -> Tensor:
    """Logarithm map of the factors as plain spheres (no q ~ -q identification)."""
    out = []
    for f, a, b in zip(manifold.factors, manifold.split(x), manifold.split(y), strict=True):
        if isinstance(f, Quaternion):
            out.append(super(Quaternion, f).logmap(a, b))
        else:
            out.append(f.logmap(a, b))
    return torch.cat(out, -1)


def metropolis(
    log_prob: Callable[[Tensor], Tensor],
    manifold: Manifold,
    init: Tensor,
    num_samples: int,
    warmup: int = 300,
    thin: int = 5,
    method: str = "rw",
    step_size: float | Sequence[float] | None = None,
    target_acceptance: float | None = None,
    generator: torch.Generator | None = None,
) -> MCMCResult:
    """Batched Metropolis-Hastings chains on a product manifold.

    Args:
        log_prob: unnormalised log density, points (C, D) -> (C,); differentiable for MALA.
        manifold: the manifold.
        init: starting points (C, D) on the manifold, one chain each, with finite log_prob.
        num_samples: total number n of samples kept over all chains.
        warmup: steps per chain before keeping samples (step sizes adapt here).
        thin: keep every thin-th state after warm-up.
        method: ``"rw"`` (geodesic random walk) or ``"mala"``.
        step_size: relative step per factor (float or one per factor, each finite and > 0);
            None derives them from the spread of init.
        target_acceptance: acceptance rate the warm-up aims for (default 0.3 / 0.574).
        generator: torch generator for the proposals and the accept/reject draws.

    Returns:
        :class:`MCMCResult` with samples of shape (n, D).
    """
    if method not in ("rw", "mala"):
        raise ValueError(f"method must be 'rw' or 'mala', got {method!r}")
    if init.dim() != 2 or init.shape[1] != manifold.D:
        raise ValueError(f"init must have shape (C, {manifold.D}), got {tuple(init.shape)}")
    if num_samples < 1 or warmup < 0 or thin < 1:
        raise ValueError(
            f"need num_samples >= 1, warmup >= 0 and thin >= 1, got {num_samples}, {warmup}, {thin}"
        )
    target = (
        target_acceptance if target_acceptance is not None else (0.3 if method == "rw" else 0.574)
    )
    if step_size is None:
        sigmas = initial_step_sizes(manifold, init)
    elif isinstance(step_size, (int, float)):
        sigmas = [float(step_size)] * len(manifold.factors)
    else:
        sigmas = [float(s) for s in step_size]
        if len(sigmas) != len(manifold.factors):
            raise ValueError(
                f"step_size must hold one value per factor ({len(manifold.factors)}), got "
                f"{len(sigmas)}"
            )
    if not all(math.isfinite(s) and s > 0 for s in sigmas):
        raise ValueError(f"step_size values must be finite and > 0, got {sigmas}")
    if not 0.0 < target < 1.0:
        raise ValueError(f"target_acceptance must lie in (0, 1), got {target}")
    manifold.check(init, "init")  # chains started off the manifold never return to it
    sigma = factor_row(manifold, sigmas, init.dtype).to(init.device)
    chains = init.shape[0]
    per_chain = math.ceil(num_samples / chains)
    total = warmup + per_chain * thin
    use_grad = method == "mala"
    geo = geometry(manifold)
    dtype, device = init.dtype, init.device

    def evaluate(points: Tensor) -> tuple[Tensor, Tensor | None]:
        if not use_grad:
            with torch.no_grad():
                return log_prob(points), None
        points = points.detach().requires_grad_(True)
        val = log_prob(points)
        finite = torch.isfinite(val)
        (g,) = torch.autograd.grad(torch.where(finite, val, 0.0).sum(), points)
        g = geo.proju(points.detach(), torch.nan_to_num(g))
        return val.detach(), g

    x = init.detach().clone()
    lp, grad = evaluate(x)
    if not torch.isfinite(lp).all():
        raise ValueError("log_prob must be finite at every initial point")
    log_s = torch.zeros(chains, 1, dtype=dtype, device=device)
    accepted = torch.zeros(chains, dtype=dtype, device=device)
    kept = []
    # About 25 tensor operations per step besides log_prob (random walk), no Python number
    # inside a tensor operation: the scale is fixed after warm-up and computed once.
    scale = sigma * log_s.exp()
    h = scale * scale
    for t in range(total):
        # An isotropic ambient Gaussian projected on the tangent space is isotropic there.
        xi = torch.randn(x.shape, generator=generator, dtype=dtype, device=device)
        step = geo.proju(x, xi).mul_(scale)
        if use_grad:
            step = torch.addcmul(step, h, grad, value=0.5)
        y = geo.expmap(x, step)
        lp_y, grad_y = evaluate(y)
        log_alpha = lp_y - lp
        if use_grad:
            fwd = torch.addcmul(_sphere_logmap(manifold, x, y), h, grad, value=-0.5)
            bwd = torch.addcmul(_sphere_logmap(manifold, y, x), h, grad_y, value=-0.5)
            log_alpha = log_alpha + ((fwd * fwd - bwd * bwd) / (2 * h)).sum(-1)
        u = torch.rand(chains, generator=generator, dtype=dtype, device=device)
        # NaN (e.g. a proposal outside the support) is never accepted: NaN comparisons fail.
        accept = torch.log(u) < log_alpha
        x = torch.where(accept[:, None], y, x)
        lp = torch.where(accept, lp_y, lp)
        if use_grad:
            grad = torch.where(accept[:, None], grad_y, grad)
        if t < warmup:
            rate = 1.0 / (t + 1) ** 0.6
            alpha = torch.nan_to_num(log_alpha, nan=-math.inf).clamp_(max=0.0).exp_()
            log_s = log_s + (alpha - target).mul_(rate)[:, None]
            scale = sigma * log_s.exp()  # fixed once warm-up ends
            if use_grad:
                h = scale * scale
        else:
            accepted += accept
            if (t - warmup + 1) % thin == 0:
                kept.append(x)  # x is a new tensor at every step: no copy needed
    states = torch.stack(kept)  # (per_chain, C, D)
    samples = manifold.projx(states.reshape(-1, manifold.D)[:num_samples])
    steps_after = max(total - warmup, 1)
    rate = accepted / steps_after
    if float(rate.mean()) < 0.05:
        warnings.warn(
            f"MCMC acceptance rate is low ({float(rate.mean()):.3f}); increase warmup",
            stacklevel=2,
        )
    return MCMCResult(samples, rate, log_s.exp().squeeze(-1), sigmas, states)
