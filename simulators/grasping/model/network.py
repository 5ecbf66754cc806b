r"""The grasp classifier :math:`d_\phi` of the paper as a ratio estimator of
:math:`\log r(S \mid h, V) = \log p(S \mid h, V) - \log p(S \mid V)`.

Roles in :mod:`sbi_manifold.inference`: the parameter is the hand configuration
:math:`\theta = h = (x, q) \in \mathbb{R}^3 \times S^3` (flat, 7 numbers), the observation is the
outcome :math:`S \in \{0, 1\}` (shape ``(1,)``) and the context is the scene :math:`c`, which
carries the TSDF :math:`V` and what the prior :math:`p(h \mid V)` needs, packed in one flat
vector (:func:`pack_context`)::

    c = [V.ravel() (N^3), p = f(V) = (x, y, z, yaw) (4), bbox low (3), bbox high (3)]

Architecture (paper, "Density ratio estimation"; encoder as VGN's):

- :math:`V` (1 x 40^3) goes through four ``Conv3d`` layers (16, 32, 64, 64 channels, kernels 5,
  3, 3, 3, stride 2, ReLU: 40 -> 20 -> 10 -> 5 -> 3) and a fully connected layer to an
  embedding :math:`e(V)`. It is computed once per scene (:meth:`embed` / :meth:`embed_grouped`)
  and reused for every grasp of that scene.
- the head is an MLP with two hidden layers of 256 units on
  :math:`[e(V), \phi(p), S, \phi(B), u, \psi(q)]` (its first layer split into a scene part,
  computed once per scene, and a grasp part; see :class:`GraspRatioNetwork`) whose output is
  the classifier's logit,
  i.e. :math:`\log \hat r`. Here :math:`u = B^{-1}(x) \in [-1, 1]^3` is the position rescaled
  through the prior's box bijection :math:`B(u) = m + s \odot u` (centre :math:`m`, half-sides
  :math:`s` of the position box of :math:`p(x \mid V)`); :math:`\phi(B) = (m / (l/2), s /
  (l/2))` gives the box itself, so that the head can also place :math:`h` in the workspace
  (table height);
  :math:`\phi(p)` is the object's position scaled by the workspace side :math:`l` and its yaw
  :math:`\gamma` as :math:`(\cos 2\gamma, \sin 2\gamma)` (a principal axis has period
  :math:`\pi`);
  :math:`\psi(q)` is either the 10 sign-invariant entries of :math:`q q^\top` (default:
  :math:`q` and :math:`-q` are the same rotation, and the prior is antipodal) or, as in the
  paper, the 4 numbers of :math:`q`.
- the head's last layer has one output per outcome,
  :math:`\log \hat r = (1 - S)\, \ell_0(h, V) + S\, \ell_1(h, V)`. With a single output, a
  head that has not yet learned to let the one scalar :math:`S` flip the meaning of every
  other feature fits the majority outcome (failures, about 90% of the prior grasps) and scores
  failures *above* successes for :math:`S = 1`; the two outputs make that dependence explicit.
  Then :math:`S` need not enter the hidden layers (``outcome_input=False``, the default): the
  hidden features depend on :math:`(h, V)` alone and are computed once per grasp for the
  positive and all the negatives of training (:math:`1 + K` outcomes per grasp), where an
  input :math:`S` (``outcome_input=True``, models saved without the field) needs a pass per
  outcome.

The packed context is :mod:`simulators.grasping.context`; the conditional prior over the same
contexts is :class:`simulators.grasping.prior.ContextGraspPrior`.
"""

from __future__ import annotations

import itertools
from collections import OrderedDict

import torch
from torch import Tensor, nn

from sbi_manifold.inference import RatioEstimator
from sbi_manifold.nn import quaternion_outer_features
from sbi_manifold.utils.shapes import broadcast_shapes
from simulators.grasping.context import context_dim, grasp_manifold, unpack_context
from simulators.grasping.hand.hands import get_hand
from simulators.grasping.model.encoder import VoxelEncoder
from simulators.grasping.model.hand_view import (
    lattice_map,
    lattice_points,
    lattice_unit,
    read_unit,
)
from simulators.grasping.model.network_config import GraspNetworkConfig
from simulators.grasping.model.scene_memo import SceneFeatureMemo
from simulators.grasping.perception.tsdf import WORKSPACE_ORIGIN
from simulators.grasping.prior.paper import position_box

__all__ = [
    "GraspNetworkConfig",
    "VoxelEncoder",
    "GraspRatioNetwork",
]

#: Batches of scene volumes a network holds for the hand view of its embeddings.
VOLUMES_HELD = 16
_TOKENS = itertools.count(1)


class GraspRatioNetwork(RatioEstimator):
    r"""The paper's :math:`d_\phi` as a :class:`RatioEstimator`: ``forward(h, S, c) -> log r``.

    Shapes: ``h`` (*, 7), ``S`` (*, 1) (float 0/1), ``c`` (*, N^3 + 10) packed by
    :func:`pack_context`.

    The head's first layer is affine in its input, so it splits into a scene part and a grasp
    part: :math:`W [f_V, S, f_h] + b = (W_V f_V + b) + w_S S + W_h f_h` with
    :math:`f_V = [e(V), \phi(p), \phi(B)]` and :math:`f_h = [u, \psi(q)]`. :meth:`embed`
    returns ``[W_V f_V + b (H), S, m, s]`` of size ``H + 7``, computed once per scene (a
    training batch of U scenes and M grasps each evaluates the scene part U times, not U M
    times, and MAP's 1000 starts share one); :meth:`log_ratio_from_embedding` adds the rest.
    The parameters are those of the unsplit layer (``head[0]``).

    Args:
        config: the architecture.
    """

    def __init__(self, config: GraspNetworkConfig | None = None) -> None:
        config = config or GraspNetworkConfig()
        super().__init__(
            grasp_manifold(),
            (1,),
            (context_dim(config.resolution),),
            embedding_dim=config.hidden_features + 1 + 6 + (2 if config.hand_view else 0),
        )
        self.config = config
        self.encoder = VoxelEncoder(config)
        q_size = 10 if config.quaternion_features == "outer" else 4
        self._scene_size = config.embedding_features + 5
        self._q_size = q_size
        lattice = (
            lattice_points(config.hand_view, *get_hand(config.hand).lattice[1:])
            if config.hand_view
            else torch.zeros(0, 3)
        )
        self._outcome_size = 1 if config.outcome_input else 0
        head_in = self._scene_size + self._outcome_size + 6 + 3 + q_size + len(lattice)
        self.register_buffer("lattice", lattice, persistent=False)
        # vec(q q^T) -> the lattice's offsets in grid_sample's coordinates (hand_view).
        self.register_buffer(
            "grasp_map", lattice_map(lattice, config.workspace_size), persistent=False
        )
        self._volumes: OrderedDict[int, Tensor] = OrderedDict()
        self._memo = SceneFeatureMemo()
        layers: list[nn.Module] = []
        for _ in range(config.num_hidden):
            layers += [nn.Linear(head_in, config.hidden_features), nn.SiLU()]
            head_in = config.hidden_features
        layers.append(nn.Linear(head_in, 2))  # one logit per outcome, see the module docstring
        self.head = nn.Sequential(*layers)

    def _first_layer(self) -> tuple[Tensor, Tensor | None, Tensor, Tensor, Tensor]:
        """Columns of ``head[0]``: ``(W_V for [e, phi(p)], w_S (None without the outcome
        input), W_V for phi(B), W_h, b)``."""
        w, e, o = self.head[0].weight, self._scene_size, self._outcome_size
        w_outcome = w[:, e] if o else None
        return w[:, :e], w_outcome, w[:, e + o : e + o + 6], w[:, e + o + 6 :], self.head[0].bias

    def _scene_features(self, context: Tensor) -> Tensor:
        """(U, C) -> (U, H + 6 (+ 2)): ``[W_V f_V + b, m, s]`` (and the hand view's volume
        token and rows), remembered for the last contexts embedded without gradients
        (:class:`SceneFeatureMemo`), whose volumes are then held again."""
        features = self._memo.recall(context, self)
        if features is None:
            return self._memo.keep(context, self, self._new_scene_features(context))
        if self.config.hand_view:
            self._hold(int(features[0, -2]), unpack_context(context, self.config.resolution)[0])
        return features

    def _new_scene_features(self, context: Tensor) -> Tensor:
        grid, pose, low, high = unpack_context(context, self.config.resolution)
        half_side = self.config.workspace_size / 2
        centre, half = position_box(low, high, self.config.prior)
        position = torch.stack(
            [pose[:, 0] / half_side, pose[:, 1] / half_side, pose[:, 2] / half_side - 1.0], dim=-1
        )
        yaw = 2.0 * pose[:, 3:4]
        scene = torch.cat([self.encoder(grid), position, torch.cos(yaw), torch.sin(yaw)], dim=-1)
        w_scene, _, w_box, _, bias = self._first_layer()
        box = torch.cat([centre / half_side, half / half_side], dim=-1)
        parts = [scene @ w_scene.T + box @ w_box.T + bias, centre, half]
        if self.config.hand_view:
            token = next(_TOKENS) % 2**23  # exact in float32
            self._hold(token, grid)
            rows = torch.arange(len(grid), dtype=centre.dtype, device=centre.device)
            parts += [torch.full_like(rows, token)[:, None], rows[:, None]]
        return torch.cat(parts, dim=-1)

    def _hold(self, token: int, grids: Tensor) -> None:
        """Hold the volumes an embedding refers to (its token and row columns) for the hand
        view, as ``grids - 1`` (what the reads use); the last ``VOLUMES_HELD`` batches of
        volumes are kept."""
        if token in self._volumes:
            self._volumes.move_to_end(token)
        else:
            self._volumes[token] = grids.detach() - 1.0
        while len(self._volumes) > VOLUMES_HELD:
            self._volumes.popitem(last=False)

    def _view_features(self, theta: Tensor, ids: Tensor, batch: torch.Size) -> Tensor:
        """Hand view of ``theta`` on the volumes named by ``ids`` (*S', 2): shape (*reduced, Q),
        ``reduced`` the batch shape with size 1 along every dimension where the reads are the
        same (it broadcasts to ``batch``), so the first layer multiplies each view once."""
        tokens = ids[..., 0].reshape(-1)
        token = int(tokens[0]) if len(tokens) else -1
        if token not in self._volumes or not bool((tokens == tokens[0]).all()):
            raise ValueError(
                "the embedding refers to scene volumes this network no longer holds (or to "
                "several batches of them); embed the contexts again"
            )
        free = self._volumes[token]
        # Read each distinct (grasp, volume) pair once: drop the dimensions along which theta
        # is broadcast and the embedding names one volume (training's K + 1 outcomes per grasp).
        rows = (
            ids[..., 1].round().long().reshape((1,) * (len(batch) - ids.dim() + 1) + ids.shape[:-1])
        )
        t_shape = (1,) * (len(batch) - theta.dim() + 1) + theta.shape[:-1]
        for d, size in enumerate(t_shape):
            if size == 1 and rows.shape[d] > 1 and bool((rows == rows.narrow(d, 0, 1)).all()):
                rows = rows.narrow(d, 0, 1)
        reduced = broadcast_shapes(t_shape, rows.shape)
        unit = lattice_unit(
            theta.expand(*reduced, 7).reshape(-1, 7), self.grasp_map, self.config.workspace_size,
            WORKSPACE_ORIGIN,
        )  # fmt: skip
        view = read_unit(free, rows.expand(reduced).reshape(-1), unit)
        return view.reshape(*reduced, -1)  # broadcasts against (*batch, Q)

    def _join(self, scene: Tensor, outcome: Tensor) -> Tensor:
        h = self.config.hidden_features
        return torch.cat([scene[..., :h], outcome, scene[..., h:]], dim=-1)

    def embed(self, x: Tensor, context: Tensor | None = None) -> Tensor:
        """``S (*B, 1)``, ``c (*B', C)`` -> ``(*broadcast(B, B'), H + 7)``; each context row is
        encoded once."""
        self.check_context(context)
        if x.shape[-1:] != (1,) or context.shape[-1:] != self.context_shape:
            raise ValueError(
                f"x must have shape (*B, 1) and context (*B, {self.context_shape[0]})"
                f", got {tuple(x.shape)} and {tuple(context.shape)}"
            )
        flat = context.reshape(-1, context.shape[-1]).float()
        scene = self._scene_features(flat).reshape(*context.shape[:-1], -1)
        batch = broadcast_shapes(x.shape[:-1], scene.shape[:-1])
        return self._join(scene.expand(*batch, scene.shape[-1]), x.float().expand(*batch, 1))

    def embed_grouped(self, x: Tensor, contexts: Tensor, context_index: Tensor) -> Tensor:
        """``S (B, 1)``, ``contexts (U, C)``, ``context_index (B,)`` -> ``(B, H + 7)``; the CNN
        and the scene part of the first layer run on the ``U`` scenes only."""
        self.check_context(contexts)
        scene = self._scene_features(contexts.float())[context_index]
        return self._join(scene, x.float())

    def views(self, grids: Tensor, grasps: Tensor) -> Tensor:
        """The hand view of ``grasps (U, M, 7)`` on their scenes' ``grids (U, N, N, N)``,
        ``(U, M, Q)``, as :meth:`log_ratio_from_embedding` reads it (for a caller that reads
        it once and passes it as ``views``)."""
        if not self.config.hand_view:
            raise ValueError("this network has no hand view")
        u, m = grasps.shape[:2]
        unit = lattice_unit(
            grasps.reshape(-1, 7), self.grasp_map, self.config.workspace_size, WORKSPACE_ORIGIN
        )
        rows = torch.arange(u, device=grasps.device).repeat_interleave(m)
        return read_unit(grids.float() - 1.0, rows, unit).reshape(u, m, -1)

    def log_ratio_from_embedding(
        self, theta: Tensor, embedding: Tensor, views: Tensor | None = None
    ) -> Tensor:
        """``h (*S, 7)``, embedding ``(*S', H + 7)`` -> log r of shape ``broadcast(S, S')``.

        The embedding is broadcast against ``h``, never copied per grasp: many grasps (or many
        negatives) of one scene share one row of it, and its gradient is a sum over them.
        ``views``: the hand view of ``h`` read beforehand (:meth:`views`), shape ``(*S, Q)``;
        it is then not read from the volumes the embedding names (training, where neither h
        nor V needs a gradient, reads each grasp's view once for all epochs)."""
        if theta.shape[-1:] != (self.theta_dim,):
            raise ValueError(f"theta must have shape (*batch, 7), got {tuple(theta.shape)}")
        try:
            batch = broadcast_shapes(theta.shape[:-1], embedding.shape[:-1])
        except RuntimeError as err:
            raise ValueError(
                f"theta batch shape {tuple(theta.shape[:-1])} and embedding batch shape "
                f"{tuple(embedding.shape[:-1])} do not broadcast"
            ) from err
        hidden, nq = self.config.hidden_features, self._q_size
        outcome = embedding[..., hidden : hidden + 1]
        scene = embedding
        if not self.config.outcome_input:
            scene = _shared_rows(embedding, hidden, theta.shape[:-1])
        sizes = [hidden, 1, 3, 3] + ([2] if self.config.hand_view else [])
        pre_scene, _, centre, half, *ids = scene.split(sizes, dim=-1)
        u = (theta[..., :3] - centre) / half
        q = theta[..., 3:]
        q_feat = quaternion_outer_features(q) if self.config.quaternion_features == "outer" else q
        _, w_outcome, _, w_grasp, _ = self._first_layer()
        q_part = q_feat @ w_grasp[:, 3 : 3 + nq].T
        pre = pre_scene + u @ w_grasp[:, :3].T + q_part
        if w_outcome is not None:
            pre = pre + outcome * w_outcome
        if views is not None and not ids:
            raise ValueError("views given to a network without a hand view")
        if ids:
            if views is None:
                view_batch = broadcast_shapes(theta.shape[:-1], pre_scene.shape[:-1])
                views = self._view_features(theta, ids[0], view_batch)
            elif views.shape[:-1] != theta.shape[:-1] or views.shape[-1] != len(self.lattice):
                raise ValueError(
                    f"views must have shape (*batch of theta, {len(self.lattice)}), got "
                    f"{tuple(views.shape)} for theta {tuple(theta.shape)}"
                )
            pre = pre + views @ w_grasp[:, 3 + nq :].T
        logits = self.head[2:](self.head[1](pre))  # log r(S=0 | h, V), log r(S=1 | h, V)
        out = (1 - outcome) * logits[..., :1] + outcome * logits[..., 1:]
        return out.squeeze(-1).expand(batch)  # (a no-op unless h or S' is empty)


def _shared_rows(embedding: Tensor, column: int, theta_batch: torch.Size) -> Tensor:
    """``embedding (*S', E)`` narrowed to size 1 along every batch dimension where ``theta`` has
    size 1 (or none) and the rows agree in every column but the outcome's (``column``): the
    ``1 + K`` outcomes of a training grasp share one scene part when S is not an input, so the
    hidden layers run once for them and the logits broadcast back over the outcomes. The
    outcome column of the result is that of the first row; the caller keeps the full one."""
    lead = embedding.dim() - 1
    offset = lead - len(theta_batch)  # batch shapes align on the right
    for d in range(lead):
        theta_size = theta_batch[d - offset] if d >= offset else 1
        if theta_size == 1 and embedding.shape[d] > 1:
            first = embedding.narrow(d, 0, 1)
            if bool((embedding[..., :column] == first[..., :column]).all()) and bool(
                (embedding[..., column + 1 :] == first[..., column + 1 :]).all()
            ):
                embedding = first
    return embedding
