r"""Networks for ratio estimation on manifolds, and manifold-aware parameter features.

A point :math:`\theta` of a product manifold enters the network through a feature map
:math:`\phi(\theta)` chosen per factor:

- Euclidean :math:`\mathbb{R}^n`: z-scoring :math:`(\theta - \mu) / \sigma` with :math:`\mu,
  \sigma` fitted on the training parameters, or the inverse box bijection
  :math:`B^{-1}(\theta) = (\theta - m) / h \in [-1, 1]^n` for a box of centre :math:`m` and
  half-width :math:`h` (the paper's position rescaling).
- Sphere :math:`S^{n}`: the unit vector itself (already bounded and smooth).
- Unit quaternions :math:`S^3 / \{\pm 1\}`: features that do not change under
  :math:`q \to -q`, so the network cannot tell a rotation's two representatives apart:
  either the 10 unique entries of :math:`q q^\top` (diagonal as :math:`2 q_i^2 - 1`, off-diagonal
  as :math:`2 q_i q_j`, all in :math:`[-1, 1]`), which determine :math:`q` up to sign, or the 9
  entries of the rotation matrix :math:`R(q)`.

:class:`RatioNetwork` is the default estimator of :math:`\log r(\theta, x \mid c)`: a residual
MLP on :math:`[\phi(\theta), e_x(x), e_c(c)]` with optional user embedding networks
:math:`e_x` (observations) and :math:`e_c` (contexts), whose output is the classifier's logit,
i.e. :math:`\log r` (Hermans et al. 2020).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass

import torch
from torch import Tensor, nn

from sbi_manifold.estimator import (
    RatioEstimator,
    batch_shape_of,
    broadcast_leading,
    broadcast_theta_embedding,
)
from sbi_manifold.folding import FoldedRatio, fold_features
from sbi_manifold.manifolds import Euclidean, Manifold, Product, Quaternion, Sphere
from sbi_manifold.rotations import quaternion_to_matrix

__all__ = [
    "quaternion_outer_features",
    "quaternion_rotation_features",
    "manifold_factor_kinds",
    "ParameterFeatures",
    "Standardize",
    "ResidualMLP",
    "RatioNetworkConfig",
    "RatioNetwork",
]

_TRIU = torch.triu_indices(4, 4, offset=1)


def quaternion_outer_features(q: Tensor) -> Tensor:
    r"""Sign-invariant features of quaternions: the 10 unique entries of :math:`q q^\top`.

    Args:
        q: unit quaternions ``(w, x, y, z)`` of shape ``(*, 4)``.

    Returns:
        Features of shape ``(*, 10)``: ``2 q_i^2 - 1`` (4) then ``2 q_i q_j`` for ``i < j`` (6).
    """
    diag = 2.0 * q * q - 1.0
    off = 2.0 * q[..., _TRIU[0]] * q[..., _TRIU[1]]
    return torch.cat([diag, off], dim=-1)


def quaternion_rotation_features(q: Tensor) -> Tensor:
    """Sign-invariant features of quaternions: the 9 entries of the rotation matrix R(q).

    Args:
        q: unit quaternions ``(w, x, y, z)`` of shape ``(*, 4)``.

    Returns:
        Row-major entries of ``R(q)``, shape ``(*, 9)``.
    """
    return quaternion_to_matrix(q).flatten(-2)


def manifold_factor_kinds(manifold: Manifold) -> list[tuple[str, int]]:
    """List ``(kind, D)`` for each factor, kind in ``{"euclidean", "sphere", "quaternion"}``."""
    factors = list(manifold.factors) if isinstance(manifold, Product) else [manifold]
    kinds = []
    for factor in factors:
        if isinstance(factor, Quaternion):
            kinds.append(("quaternion", int(factor.D)))
        elif isinstance(factor, Sphere):
            kinds.append(("sphere", int(factor.D)))
        elif isinstance(factor, Euclidean):
            kinds.append(("euclidean", int(factor.D)))
        else:
            raise ValueError(f"manifold factor {factor!r} has no feature map.")
    return kinds


class ParameterFeatures(nn.Module):
    r"""Feature map :math:`\phi(\theta)` of points of a (product) manifold.

    Args:
        manifold: the parameter manifold (``Euclidean``, ``Sphere``, ``Quaternion`` or a
            ``Product`` of these).
        theta: training parameters of shape ``(N, D)`` used to fit the z-scoring of Euclidean
            factors (ignored for ``euclidean="box"``/``"none"``).
        quaternion: ``"outer"`` (10 entries of ``q q^T``) or ``"rotation"`` (9 entries of R(q)).
        euclidean: ``"zscore"``, ``"box"`` (needs ``bounds``) or ``"none"``.
        bounds: ``(low, high)`` tensors of shape ``(n_euclidean,)`` covering all Euclidean
            coordinates in order, for ``euclidean="box"``.

    Attributes:
        num_features: size ``F`` of the output.
    """

    def __init__(
        self,
        manifold: Manifold,
        theta: Tensor | None = None,
        quaternion: str = "outer",
        euclidean: str = "zscore",
        bounds: tuple[Tensor, Tensor] | None = None,
    ) -> None:
        super().__init__()
        if quaternion not in ("outer", "rotation"):
            raise ValueError(f"quaternion must be 'outer' or 'rotation', got {quaternion!r}.")
        if euclidean not in ("zscore", "box", "none"):
            raise ValueError(f"euclidean must be 'zscore', 'box' or 'none', got {euclidean!r}.")
        self.kinds = manifold_factor_kinds(manifold)
        self.dims = [d for _, d in self.kinds]
        self.quaternion = quaternion
        self.euclidean = euclidean
        starts = [sum(self.dims[:i]) for i in range(len(self.dims))]
        eu_index = [
            start + j
            for start, (kind, d) in zip(starts, self.kinds, strict=True)
            if kind == "euclidean"
            for j in range(d)
        ]
        self.register_buffer("eu_index", torch.tensor(eu_index, dtype=torch.long))
        loc, scale = self._fit_euclidean(theta, bounds)
        self.register_buffer("loc", loc)
        self.register_buffer("scale", scale)
        quaternion_size = 10 if quaternion == "outer" else 9
        self.num_features = sum(
            quaternion_size if kind == "quaternion" else d for kind, d in self.kinds
        )

    def _fit_euclidean(
        self, theta: Tensor | None, bounds: tuple[Tensor, Tensor] | None
    ) -> tuple[Tensor, Tensor]:
        n = len(self.eu_index)
        loc, scale = torch.zeros(n), torch.ones(n)
        if n == 0 or self.euclidean == "none":
            return loc, scale
        if self.euclidean == "box":
            if bounds is None:
                raise ValueError("bounds=(low, high) is required for euclidean='box'.")
            low, high = (torch.as_tensor(b, dtype=torch.float32).reshape(-1) for b in bounds)
            if low.shape != (n,) or high.shape != (n,) or not bool((high > low).all()):
                raise ValueError(f"bounds must be two tensors of shape ({n},) with high > low.")
            return (low + high) / 2, (high - low) / 2
        if theta is not None:
            values = theta.detach().reshape(-1, sum(self.dims))[:, self.eu_index].float()
            loc = values.mean(0)
            std = values.std(0) if values.shape[0] > 1 else torch.ones(n)
            scale = torch.where(std > 1e-8, std, torch.ones_like(std))
        return loc, scale

    def forward(self, theta: Tensor) -> Tensor:
        """Map ``theta`` of shape ``(*, D)`` to features of shape ``(*, num_features)``."""
        parts = []
        eu_seen = 0
        for (kind, d), piece in zip(self.kinds, theta.split(self.dims, dim=-1), strict=True):
            if kind == "euclidean":
                loc = self.loc[eu_seen : eu_seen + d]
                scale = self.scale[eu_seen : eu_seen + d]
                parts.append((piece - loc) / scale)
                eu_seen += d
            elif kind == "sphere":
                parts.append(piece)
            elif self.quaternion == "outer":
                parts.append(quaternion_outer_features(piece))
            else:
                parts.append(quaternion_rotation_features(piece))
        return torch.cat(parts, dim=-1)


class Standardize(nn.Module):
    """Z-score inputs of event shape ``event_shape`` elementwise with fitted statistics.

    Args:
        event_shape: event shape of one input.
        data: optional samples of shape ``(N, *event_shape)`` to fit mean and standard deviation;
            without it the map is the identity until a state dict sets the statistics.
    """

    def __init__(self, event_shape: tuple[int, ...], data: Tensor | None = None) -> None:
        super().__init__()
        self.event_shape = tuple(event_shape)
        n = math.prod(self.event_shape)
        loc, scale = torch.zeros(n), torch.ones(n)
        if data is not None and data.shape[0] > 1:
            flat = data.detach().reshape(data.shape[0], n).float()
            loc, std = flat.mean(0), flat.std(0)
            scale = torch.where(std > 1e-8, std, torch.ones_like(std))
        self.register_buffer("loc", loc)
        self.register_buffer("scale", scale)

    def forward(self, value: Tensor) -> Tensor:
        """``(*B, *event_shape) -> (*B, *event_shape)``."""
        batch = value.shape[: value.dim() - len(self.event_shape)]
        return ((value.reshape(*batch, -1) - self.loc) / self.scale).reshape(value.shape)


class ResidualMLP(nn.Module):
    """Residual MLP ``R^in -> R^out``: a linear layer, ``num_blocks`` pre-activation residual
    blocks of two linear layers, then a linear read-out.

    Args:
        in_features, out_features: input and output sizes.
        hidden_features: width of the hidden layers.
        num_blocks: number of residual blocks.
        activation: activation module class.
    """

    def __init__(
        self,
        in_features: int,
        out_features: int = 1,
        hidden_features: int = 128,
        num_blocks: int = 2,
        activation: type[nn.Module] = nn.SiLU,
    ) -> None:
        super().__init__()
        self.inp = nn.Linear(in_features, hidden_features)
        self.blocks = nn.ModuleList(
            nn.Sequential(
                activation(),
                nn.Linear(hidden_features, hidden_features),
                activation(),
                nn.Linear(hidden_features, hidden_features),
            )
            for _ in range(num_blocks)
        )
        self.out = nn.Sequential(activation(), nn.Linear(hidden_features, out_features))

    def forward(self, value: Tensor) -> Tensor:
        """``(N, in_features) -> (N, out_features)``."""
        return self.from_first_layer(self.inp(value))

    def from_first_layer(self, h: Tensor) -> Tensor:
        """The network after its input layer: ``(*, hidden_features) -> (*, out_features)``
        (for callers that compute the first layer's output another way)."""
        for block in self.blocks:
            h = h + block(h)
        return self.out(h)


@dataclass
class RatioNetworkConfig:
    """Architecture of a :class:`RatioNetwork` (plain values, stored in checkpoints)."""

    x_shape: tuple[int, ...]
    context_shape: tuple[int, ...] | None = None
    hidden_features: int = 128
    num_blocks: int = 2
    quaternion_features: str = "outer"
    euclidean_features: str = "zscore"
    z_score_x: bool = True
    z_score_context: bool = True
    custom_embedding: bool = False
    bilinear: bool = False

    def to_dict(self) -> dict:
        """Plain-type dictionary (tuples become lists)."""
        out = asdict(self)
        out["x_shape"] = list(self.x_shape)
        out["context_shape"] = None if self.context_shape is None else list(self.context_shape)
        return out

    @classmethod
    def from_dict(cls, values: dict) -> RatioNetworkConfig:
        """Inverse of :meth:`to_dict`."""
        values = dict(values)
        values["x_shape"] = tuple(values["x_shape"])
        if values.get("context_shape") is not None:
            values["context_shape"] = tuple(values["context_shape"])
        return cls(**values)


def _output_size(net: nn.Module, event_shape: tuple[int, ...]) -> int:
    """Size of ``net``'s flat output for a dummy batch of two zero inputs."""
    was_training = net.training
    net.eval()
    with torch.no_grad():
        out = net(torch.zeros(2, *event_shape))
    net.train(was_training)
    return int(out.reshape(2, -1).shape[1])


class RatioNetwork(RatioEstimator):
    r"""Default estimator of :math:`\log r(\theta, x \mid c)`: a residual MLP on
    :math:`[\phi(\theta), e_x(x), e_c(c)]`.

    Args:
        manifold: the parameter manifold.
        x_shape: event shape of one observation.
        context_shape: event shape of one context, or ``None``.
        embedding_net: module ``(N, *x_shape) -> (N, E_x)``; default: flatten.
        context_embedding_net: module ``(N, *context_shape) -> (N, E_c)``; default: flatten.
            Both receive their inputs after the (optional) z-scoring below.
        theta_features: a :class:`ParameterFeatures`; default: one with no fitted statistics.
        hidden_features, num_blocks: size of the residual MLP head.
        x_standardize, context_standardize: :class:`Standardize` modules applied before the
            embedding nets (default: unfitted, i.e. the identity).
        bilinear: add the interaction :math:`\phi(\theta)^\top W e` (initialised at 0) to the
            MLP's output; it holds exponential-family log likelihoods such as
            :math:`\kappa\, \theta^\top x` exactly.

    Use :meth:`from_data` to fit all standardisations on training data.
    """

    def __init__(
        self,
        manifold: Manifold,
        x_shape: tuple[int, ...],
        context_shape: tuple[int, ...] | None = None,
        embedding_net: nn.Module | None = None,
        context_embedding_net: nn.Module | None = None,
        theta_features: ParameterFeatures | None = None,
        hidden_features: int = 128,
        num_blocks: int = 2,
        x_standardize: Standardize | None = None,
        context_standardize: Standardize | None = None,
        bilinear: bool = False,
    ) -> None:
        super().__init__(manifold, x_shape, context_shape)
        self.theta_features = (
            theta_features if theta_features is not None else ParameterFeatures(manifold)
        )
        self.x_standardize = (
            x_standardize if x_standardize is not None else Standardize(self.x_shape)
        )
        self.embedding_net = embedding_net if embedding_net is not None else nn.Flatten()
        ex = _output_size(nn.Sequential(self.x_standardize, self.embedding_net), self.x_shape)
        ec = 0
        if context_shape is not None:
            self.context_standardize = (
                context_standardize
                if context_standardize is not None
                else Standardize(self.context_shape)
            )
            self.context_embedding_net = (
                context_embedding_net if context_embedding_net is not None else nn.Flatten()
            )
            ec = _output_size(
                nn.Sequential(self.context_standardize, self.context_embedding_net),
                self.context_shape,
            )
        self.embedding_dim = ex + ec
        self.head = ResidualMLP(
            self.theta_features.num_features + self.embedding_dim, 1, hidden_features, num_blocks
        )
        self.bilinear = (
            nn.Bilinear(self.theta_features.num_features, self.embedding_dim, 1, bias=False)
            if bilinear
            else None
        )
        if self.bilinear is not None:
            nn.init.zeros_(self.bilinear.weight)
        self.config = RatioNetworkConfig(
            x_shape=self.x_shape,
            context_shape=self.context_shape,
            hidden_features=hidden_features,
            num_blocks=num_blocks,
            quaternion_features=self.theta_features.quaternion,
            euclidean_features=self.theta_features.euclidean,
            z_score_x=x_standardize is not None,
            z_score_context=context_standardize is not None,
            custom_embedding=embedding_net is not None or context_embedding_net is not None,
            bilinear=bilinear,
        )

    @classmethod
    def from_data(
        cls,
        manifold: Manifold,
        theta: Tensor,
        x: Tensor,
        context: Tensor | None = None,
        embedding_net: nn.Module | None = None,
        context_embedding_net: nn.Module | None = None,
        hidden_features: int = 128,
        num_blocks: int = 2,
        quaternion_features: str = "outer",
        euclidean_features: str = "zscore",
        bounds: tuple[Tensor, Tensor] | None = None,
        z_score_x: bool | None = None,
        z_score_context: bool | None = None,
        bilinear: bool = False,
    ) -> RatioNetwork:
        """Build a network whose standardisations are fitted on training data.

        Args:
            manifold: the parameter manifold.
            theta: training parameters ``(N, D)``.
            x: training observations ``(N, *x_shape)``.
            context: training contexts ``(N, *context_shape)`` or ``None``.
            embedding_net, context_embedding_net: optional user modules (see
                :class:`RatioNetwork`).
            hidden_features, num_blocks: size of the residual MLP head.
            quaternion_features, euclidean_features, bounds: options of
                :class:`ParameterFeatures`.
            z_score_x, z_score_context: z-score the raw inputs; default ``True`` without a
                user embedding net, ``False`` with one.
            bilinear: add the bilinear interaction term (see :class:`RatioNetwork`).
        """
        x_shape = tuple(x.shape[1:])
        context_shape = None if context is None else tuple(context.shape[1:])
        z_x = embedding_net is None if z_score_x is None else z_score_x
        z_c = context_embedding_net is None if z_score_context is None else z_score_context
        features = ParameterFeatures(
            manifold, theta, quaternion_features, euclidean_features, bounds
        )
        return cls(
            manifold,
            x_shape,
            context_shape,
            embedding_net=embedding_net,
            context_embedding_net=context_embedding_net,
            theta_features=features,
            hidden_features=hidden_features,
            num_blocks=num_blocks,
            x_standardize=Standardize(x_shape, x) if z_x else None,
            context_standardize=(
                Standardize(context_shape, context) if (z_c and context is not None) else None
            ),
            bilinear=bilinear,
        )

    @classmethod
    def from_config(cls, manifold: Manifold, config: RatioNetworkConfig) -> RatioNetwork:
        """Rebuild an untrained network with the architecture ``config`` (for checkpoints);
        fitted statistics come back with the state dict."""
        if config.custom_embedding:
            raise ValueError(
                "this network uses user embedding nets, which a config cannot rebuild: pass an "
                "estimator with the same architecture to load the weights into."
            )
        features = ParameterFeatures(
            manifold, None, config.quaternion_features, config.euclidean_features,
            bounds=_unit_bounds(manifold) if config.euclidean_features == "box" else None,
        )  # fmt: skip
        return cls(
            manifold,
            config.x_shape,
            config.context_shape,
            theta_features=features,
            hidden_features=config.hidden_features,
            num_blocks=config.num_blocks,
            bilinear=config.bilinear,
        )

    def _embed_x(self, x: Tensor) -> Tensor:
        bx = batch_shape_of(x, self.x_shape, "x")
        ex = self.embedding_net(self.x_standardize(x).reshape(-1, *self.x_shape))
        return ex.reshape(*bx, -1)

    def _embed_context(self, context: Tensor) -> Tensor:
        bc = batch_shape_of(context, self.context_shape, "context")
        flat = self.context_standardize(context).reshape(-1, *self.context_shape)
        return self.context_embedding_net(flat).reshape(*bc, -1)

    def embed(self, x: Tensor, context: Tensor | None = None) -> Tensor:
        """``x (*B, *x_shape)``, ``context (*B', *context_shape)`` -> ``(*broadcast, E)``.

        Each tensor is embedded on its own batch shape before broadcasting, so a context of
        shape ``(G, 1, *C)`` against ``x`` of shape ``(G, K, *X)`` is embedded ``G`` times.
        """
        self.check_context(context)
        ex = self._embed_x(x)
        if context is None:
            return ex
        ec = self._embed_context(context)
        ex, ec, _ = broadcast_leading(ex, ec, "x", "context")
        return torch.cat([ex, ec], dim=-1)

    def embed_grouped(self, x: Tensor, contexts: Tensor, context_index: Tensor) -> Tensor:
        """``x (B, *X)``, ``contexts (U, *C)``, ``context_index (B,)`` -> ``(B, E)``; each of
        the ``U`` contexts goes through the context network once."""
        self.check_context(contexts)
        return torch.cat([self._embed_x(x), self._embed_context(contexts)[context_index]], dim=-1)

    def log_ratio_given(self, embedding: Tensor) -> Callable[[Tensor], Tensor]:
        """``theta (*S, D) -> log r (broadcast(S, S'))`` at ``embedding (*S', E)``, with the
        embedding and the feature map folded into the first layer (:mod:`sbi_manifold.folding`;
        detached from the weights). Networks with the bilinear term use the plain form."""
        if embedding.dim() < 1 or embedding.shape[-1] != self.embedding_dim:
            raise ValueError(
                f"embedding must have shape (*batch, {self.embedding_dim}), got "
                f"{tuple(embedding.shape)}."
            )
        fold = fold_features(self.theta_features) if self.bilinear is None else None
        if fold is not None:
            return FoldedRatio(self.theta_features, fold, self.head, embedding)
        return super().log_ratio_given(embedding)

    def log_ratio_from_embedding(self, theta: Tensor, embedding: Tensor) -> Tensor:
        """``theta (*S, D)``, ``embedding (*S', E)`` -> log r of shape ``broadcast(S, S')``."""
        theta_flat, emb_flat, batch = broadcast_theta_embedding(theta, embedding, self.theta_dim)
        features = self.theta_features(theta_flat)
        out = self.head(torch.cat([features, emb_flat], dim=-1))
        if self.bilinear is not None:
            out = out + self.bilinear(features, emb_flat)
        return out.reshape(batch)


def _unit_bounds(manifold: Manifold) -> tuple[Tensor, Tensor]:
    n = sum(d for kind, d in manifold_factor_kinds(manifold) if kind == "euclidean")
    return -torch.ones(n), torch.ones(n)
