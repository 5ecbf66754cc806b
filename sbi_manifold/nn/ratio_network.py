r""":class:`RatioNetwork`, the default estimator of :math:`\log r(\theta, x \mid c)`: a residual
MLP on :math:`[\phi(\theta), e_x(x), e_c(c)]` with optional user embedding networks
:math:`e_x` (observations) and :math:`e_c` (contexts), whose output is the classifier's logit,
i.e. :math:`\log r` (Hermans et al. 2020). :math:`\phi` is a
:class:`~sbi_manifold.nn.features.ParameterFeatures` map of the manifold.
"""

from __future__ import annotations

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
from sbi_manifold.manifolds import Manifold
from sbi_manifold.nn.features import ParameterFeatures, manifold_factor_kinds
from sbi_manifold.nn.layers import ResidualMLP, Standardize

__all__ = ["RatioNetworkConfig", "RatioNetwork"]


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
            # unfitted (the identity) until the state dict sets them; kept so that the rebuilt
            # network's config, and a checkpoint written from it, equal the original's
            x_standardize=Standardize(config.x_shape) if config.z_score_x else None,
            context_standardize=(
                Standardize(config.context_shape)
                if config.z_score_context and config.context_shape is not None
                else None
            ),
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
