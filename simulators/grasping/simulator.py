"""``GraspSimulator``: the grasping forward model of the paper, behind one small API.

The data-generating process (paper, section "Data generation"):

    z ~ p(z)                      latent scene: object, table pose, object pose, tau, mu, gamma
    I_k ~ p(I | z, T_WC^k)        noisy depth images along the camera trajectory
    V = f(I_1..K, Gamma_1..K)     TSDF fusion: V (40^3) for the network, V_fine (120^3)
    h ~ p(h | V)                  grasp prior over R^3 x S^3 (``prior.scene_prior``)
    S ~ p(S | h, z)               one trial of the floating hand (``trial.GraspTrial``)

Usage::

    sim = GraspSimulator(object_set="train")
    scene = sim.sample_scene(seed=0)      # z, depth images, scene.tsdf (40, 40, 40) float32
    prior = sim.prior(scene)              # Distribution over h, event_shape (7,)
    outcome = sim.simulate(h, scene)      # Outcome(success, reason)
    outcomes = sim.simulate_many(hs, scene)

The library's simulator protocol (:class:`sbi_manifold.simulator.Simulator`), with the packed
scene context c of :mod:`simulators.grasping.context` (V and what the prior reads from it)::

    sim.manifold                          # R^3 x S^3, h as 7 numbers
    contexts = sim.sample_contexts(8, seed=0)   # (8, N^3 + 10): 8 scenes
    sim.prior(contexts)                   # p(h | V), batch_shape (8,)
    x = sim.simulate_batch(h, contexts, index)  # (n, 1) float: S of each grasp

so ``ManifoldNRE(sim).simulate(n, per_context=64).train()`` runs; a context must come from
``sample_contexts`` of the same simulator (its scene, z included, is what a trial needs; a TSDF
from elsewhere has none).

One pybullet DIRECT client per simulator holds the hand and the current scene's table and
object. Trials of one scene run in that world, reset between trials (``restoreState``), never
rebuilt; asking for another scene's trial rebuilds the world from that scene's latent z, which
reproduces it exactly.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
from dataclasses import dataclass, field, replace

import numpy as np
import pybullet as pb
import torch

from sbi_manifold.manifolds import Product
from sbi_manifold.utils.random import seeded
from simulators.grasping.context import check_grasps, grasp_manifold, pack_context
from simulators.grasping.data.shards import scene_seed
from simulators.grasping.hand.base import Hand
from simulators.grasping.hand.hands import DEFAULT_HAND, as_hand
from simulators.grasping.hand.trial import GraspTrial, Outcome, TrialConfig
from simulators.grasping.perception.camera import CameraIntrinsics, camera_extrinsics
from simulators.grasping.perception.depth import add_dex_noise, render_depths
from simulators.grasping.perception.observation import Scene
from simulators.grasping.perception.tsdf import NoObjectError, tsdf_from_depth
from simulators.grasping.prior.feasible import NoFeasibleGraspError
from simulators.grasping.prior.paper import ContextGraspPrior, PriorConfig, scene_prior
from simulators.grasping.robot.cell import ArmCell
from simulators.grasping.world.objects import ObjectSet
from simulators.grasping.world.objects import object_set as get_object_set
from simulators.grasping.world.scene import Latent, SceneConfig, World, sample_latent

__all__ = ["SimulatorConfig", "Scene", "GraspSimulator", "check_grasps"]


@dataclass(frozen=True)
class SimulatorConfig:
    """Everything a ``GraspSimulator`` needs besides the object set (defaults: the paper's).

    Args:
        scene: the latent prior p(z) and the world.
        trial: the grasp trial (timing, pre-grasp, lift) and the Robotiq's controller (None:
            the hand's default trial, ``Hand.default_trial``).
        hand: the hand (``hand.base.Hand``), or its registered name, or the Robotiq 3F's
            ``HandGeometry`` (that hand with those dimensions); default the Robotiq 3F.
        prior: the grasp prior's parameters.
        intrinsics: the depth camera.
        num_views: cameras on the trajectory around the workspace.
        resolution: N of the network's TSDF (40).
        fine_resolution: N of the fine TSDF (120), for collision checks and pictures.
        depth_noise: add the "dex" noise to the depth images.
        renderer: "raycast" or "pybullet" (None: the perception module's default).
    """

    scene: SceneConfig = field(default_factory=SceneConfig)
    trial: TrialConfig | None = None
    hand: Hand = field(default_factory=as_hand)
    prior: PriorConfig = field(default_factory=PriorConfig)
    intrinsics: CameraIntrinsics = field(default_factory=CameraIntrinsics)
    num_views: int = 6
    resolution: int = 40
    fine_resolution: int = 120
    depth_noise: bool = True
    renderer: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "hand", as_hand(self.hand))
        if self.trial is None:
            object.__setattr__(self, "trial", self.hand.default_trial())
        d_prior = self.prior.clearance.pregrasp_distance
        if d_prior != self.trial.pregrasp_distance:
            raise ValueError(
                f"SimulatorConfig: the prior's clearance uses a pre-grasp distance of {d_prior} m "
                f"and the trial one of {self.trial.pregrasp_distance} m; they must agree"
            )


def _digest(context: torch.Tensor) -> bytes:
    return hashlib.sha1(context.detach().float().cpu().numpy().tobytes()).digest()


class GraspSimulator:
    """The grasping forward model: scenes, their grasp prior, and grasp trials.

    Args:
        object_set: the object set: "train", "val", "test", "pybullet:random_urdfs",
            "pybullet:objects" (evaluation only), a folder of meshes / URDFs, or an
            ``ObjectSet``; unknown names raise ValueError, missing folders FileNotFoundError.
        config: simulator configuration.
        arm: None, the floating hand (the default: cheap, for data generation), or "ur5":
            every grasp is executed by the UR5 arm through IK, a planned path and the lift
            (``robot.cell``), adding the reasons "unreachable", "no_path", "arm_collision".
        hand: the hand's registered name (``hand.hands``): "robotiq_3f" (the default) or
            "parallel_jaw"; None: the config's hand. Unknown names raise ValueError.
    """

    def __init__(
        self,
        object_set: str | os.PathLike | ObjectSet = "train",
        config: SimulatorConfig | None = None,
        arm: str | None = None,
        hand: str | Hand | None = None,
    ) -> None:
        if arm not in (None, "ur5"):
            raise ValueError(f"arm must be None (the floating hand) or 'ur5', got {arm!r}")
        if config is None:
            config = SimulatorConfig(hand=DEFAULT_HAND if hand is None else hand)
        if hand is not None:
            hand = as_hand(hand)
            if config.hand != hand and config.hand != as_hand(DEFAULT_HAND):
                raise ValueError(
                    f"hand={hand.name!r} and a config of the hand {config.hand.name!r}: pass one"
                )
            # a config at its hand's default trial takes this hand's default trial
            own = config.trial != config.hand.default_trial()
            config = replace(config, hand=hand, trial=config.trial if own else None)
        self.objects = get_object_set(object_set, hand=config.hand)
        self.config = config
        self.extrinsics = np.stack(
            camera_extrinsics(self.config.num_views, self.config.scene.workspace_size)
        )
        self.client = pb.connect(pb.DIRECT)
        self._trial = GraspTrial(self.client, config=self.config.trial, hand=self.config.hand)
        self._world: World | None = None
        self._context_seeds: dict[bytes, int] = {}  # sample_contexts: context digest -> seed
        self._last_scene: Scene | None = None
        self.arm = arm
        self._cell = (
            ArmCell(self.objects, self._trial, self.config.scene, self.config.hand)
            if arm == "ur5"
            else None
        )

    # ---------------------------------------------------------------- lifetime
    def close(self) -> None:
        """Disconnect the pybullet client (the simulator is unusable afterwards)."""
        if getattr(self, "_cell", None) is not None:
            self._cell.close()
        if getattr(self, "client", None) is not None:
            with contextlib.suppress(Exception):  # already gone, e.g. at interpreter exit
                pb.disconnect(physicsClientId=self.client)
            self.client = None

    def __enter__(self) -> GraspSimulator:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        self.close()

    # ------------------------------------------------------------------ scenes
    def world(self, latent: Latent) -> World:
        """The pybullet world of ``latent``, built unless it is the current one."""
        if self.client is None:
            raise RuntimeError("GraspSimulator is closed")
        if self._world is not None and self._world.latent == latent:
            return self._world
        if self._world is not None:
            self._world.remove()
        self._world = World(self.client, latent, self.objects, self.config.scene)
        self._trial.set_world(self._world.table_id, self._world.object_id)
        return self._world

    def sample_scene(self, seed: int) -> Scene:
        """Draw z from ``seed``, render the noisy depth images and fuse the TSDFs.

        Everything (z and the depth noise) follows from ``seed``, an int >= 0: the same seed
        gives the same scene, bit for bit.
        """
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"the scene seed must be an int >= 0, got {seed!r}")
        cfg = self.config
        latent = sample_latent(int(seed), self.objects, cfg.scene)
        world = self.world(latent)
        depths = render_depths(
            cfg.intrinsics,
            list(self.extrinsics),
            meshes=world.meshes(),
            client_id=self.client,
            renderer=cfg.renderer,
        )
        if cfg.depth_noise:
            rng = np.random.default_rng([int(seed), 1])
            depths = np.stack([add_dex_noise(d, rng) for d in depths])
        size = cfg.scene.workspace_size
        origin = (-size / 2, -size / 2, 0.0)
        volume = tsdf_from_depth(
            depths,
            cfg.intrinsics,
            self.extrinsics,
            size=size,
            resolution=cfg.resolution,
            origin=origin,
        )
        try:
            low, high = volume.object_bbox()
            pose = volume.object_pose()
        except NoObjectError as err:
            raise NoObjectError(
                f"sample_scene(seed={seed}): the TSDF shows no object ({latent.object_name}): {err}"
            ) from err
        return Scene(
            seed=int(seed),
            latent=latent,
            tsdf=volume.grid,
            bbox=(np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)),
            object_pose=np.asarray(pose, dtype=np.float32),
            depths=np.asarray(depths, dtype=np.float32),
            extrinsics=self.extrinsics.copy(),
            intrinsics=cfg.intrinsics,
            volume=volume,
            fine_resolution=cfg.fine_resolution,
        )

    def prior(self, scene: Scene | torch.Tensor) -> torch.distributions.Distribution:
        """p(h | V), event_shape (7,): uniform over the scene's object bounding box x the
        orientation mixture over the hand's modes, truncated to the grasps that V does not rule out
        (``config.prior.kind == "feasible"``, the default) or not (``"paper"``).

        Args:
            scene: a ``Scene``, or packed contexts ``(B, N^3 + 10)`` (batch_shape (B,)).
        """
        if isinstance(scene, torch.Tensor):
            size = self.config.scene.workspace_size
            prior = ContextGraspPrior(
                self.config.prior, self.config.resolution, size, self.config.hand
            )
            return prior(scene)
        points = torch.as_tensor(scene.volume.object_points(), dtype=torch.float32)
        return scene_prior(
            scene.bbox[0], scene.bbox[1], points, self.config.prior, self.config.hand
        )

    def prior_grasps(self, scene: Scene, num: int, seed: int) -> np.ndarray:
        """``num`` draws h_1..h_num ~ p(h | V) of ``scene``, shape (num, 7) float64, with
        torch's generator forked and seeded by ``seed`` (the caller's stream is left as it was).

        Data generation draws a scene's M grasps this way with its scene seed, so the same
        (scene, num, seed) gives the committed grasps again.

        Raises:
            NoFeasibleGraspError: V leaves the hand no feasible grasp.
        """
        with seeded(seed):
            return self.prior(scene).sample((num,)).double().numpy()

    # ------------------------------------------------------------------ trials
    def simulate(self, h, scene: Scene) -> Outcome:
        """Run one grasp trial of h = (x, y, z, qw, qx, qy, qz), shape (7,), in ``scene``."""
        arr = check_grasps(h)
        if arr.shape[0] != 1:
            raise ValueError(
                f"simulate takes one grasp of shape (7,), got {arr.shape[0]}; use simulate_many"
            )
        return self._run(arr, scene)[0]

    def simulate_many(self, hs, scene: Scene) -> list[Outcome]:
        """Run the trials of hs, shape (N, 7), one after the other in the scene's world."""
        return self._run(check_grasps(hs), scene)

    def _run(self, arr: np.ndarray, scene: Scene) -> list[Outcome]:
        self.world(scene.latent)
        tau = scene.latent.tau
        if self._cell is not None:
            self._cell.set_scene(scene.latent, scene.fine_volume)
            return [self._cell.run(row, tau) for row in arr]
        return [self._trial.run(row[:3], row[3:], tau) for row in arr]

    # ------------------------------------------------- the simulator protocol
    @property
    def manifold(self) -> Product:
        """The grasp manifold R^3 x S^3 (h as 7 numbers)."""
        return grasp_manifold()

    #: The network of this problem is a whole ratio estimator
    #: (:class:`~simulators.grasping.model.network.GraspRatioNetwork`), not an embedding.
    embedding_net = None

    def sample_contexts(self, num: int, seed: int | None = None) -> torch.Tensor:
        """The packed contexts ``(num, N^3 + 10)`` of ``num`` scenes: scene seeds
        ``scene_seed(seed, j)``, j = 0, 1, ..., skipping those whose TSDF shows no object or
        leaves the hand no feasible grasp (as data generation does). Each scene is remembered
        by its context for :meth:`simulate_batch`."""
        if num < 1:
            raise ValueError(f"num must be >= 1, got {num}")
        contexts, j = [], 0
        while len(contexts) < num:
            seed_j = scene_seed(0 if seed is None else seed, j)
            j += 1
            try:
                scene = self.sample_scene(seed_j)
                self.prior_grasps(scene, 1, seed_j)
            except (NoObjectError, NoFeasibleGraspError):
                continue
            context = pack_context(scene.tsdf, scene.object_pose, scene.bbox[0], scene.bbox[1])
            self._context_seeds[_digest(context)] = seed_j
            self._last_scene = scene
            contexts.append(context)
        return torch.stack(contexts)

    def simulate_batch(
        self,
        theta,
        context: torch.Tensor | None = None,
        context_index: torch.Tensor | None = None,
        seed: int | None = None,
    ) -> torch.Tensor:
        """The outcomes S ``(n, 1)`` float32 (1 = success) of the grasps ``theta (n, 7)``, row
        ``i`` in the scene of ``context[context_index[i]]`` (or ``context[i]``). A trial is a
        function of h and z alone, so ``seed`` changes nothing.

        Raises:
            ValueError: no context, or one that :meth:`sample_contexts` did not make here.
        """
        if context is None:
            raise ValueError("a grasp trial needs its scene: pass contexts from sample_contexts")
        grasps = check_grasps(theta)
        index = (
            torch.arange(len(grasps)) if context_index is None else torch.as_tensor(context_index)
        )
        if index.shape != (len(grasps),):
            raise ValueError(
                f"context_index must have shape ({len(grasps)},), got {tuple(index.shape)}"
            )
        success = np.zeros((len(grasps), 1), dtype=np.float32)
        for u in torch.unique(index).tolist():
            rows = (index == u).nonzero().flatten().numpy()
            scene = self._scene_of(torch.as_tensor(context[u]))
            success[rows, 0] = [o.success for o in self._run(grasps[rows], scene)]
        return torch.from_numpy(success)

    def _scene_of(self, context: torch.Tensor) -> Scene:
        """The scene a context of :meth:`sample_contexts` was packed from (re-drawn from its
        seed, which gives it back bit for bit, unless it is the last one drawn)."""
        key = _digest(context)
        if key not in self._context_seeds:
            raise ValueError(
                "this context was not made by sample_contexts of this simulator: a grasp trial "
                "needs the scene's latent z, which a TSDF alone does not give"
            )
        seed = self._context_seeds[key]
        if self._last_scene is None or self._last_scene.seed != seed:
            self._last_scene = self.sample_scene(seed)
        return self._last_scene

    @property
    def hand(self) -> Hand:
        """The hand of every trial (``hand.base.Hand``)."""
        return self.config.hand

    @property
    def trial(self) -> GraspTrial:
        """The trial runner (its hand body, controller and configuration)."""
        return self._trial

    @property
    def cell(self) -> ArmCell | None:
        """The UR5 cell executing the grasps (``arm="ur5"``), or None (the floating hand)."""
        return self._cell
