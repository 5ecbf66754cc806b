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

One pybullet DIRECT client per simulator holds the hand and the current scene's table and
object. Trials of one scene run in that world, reset between trials (``restoreState``), never
rebuilt; asking for another scene's trial rebuilds the world from that scene's latent z, which
reproduces it exactly.
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass, field

import numpy as np
import pybullet as pb
import torch

from simulators.grasping.hand.model import HandGeometry
from simulators.grasping.hand.trial import GraspTrial, Outcome, TrialConfig
from simulators.grasping.perception.camera import CameraIntrinsics, camera_extrinsics
from simulators.grasping.perception.depth import add_dex_noise, render_depths
from simulators.grasping.perception.tsdf import NoObjectError, TSDFVolume, tsdf_from_depth
from simulators.grasping.prior.paper import PriorConfig, scene_prior
from simulators.grasping.robot.cell import ArmCell
from simulators.grasping.world.objects import ObjectSet
from simulators.grasping.world.objects import object_set as get_object_set
from simulators.grasping.world.scene import Latent, SceneConfig, World, sample_latent

__all__ = ["SimulatorConfig", "Scene", "GraspSimulator", "check_grasps"]

#: A quaternion counts as unit when | |q| - 1 | is at most this.
UNIT_TOLERANCE = 1e-4


@dataclass(frozen=True)
class SimulatorConfig:
    """Everything a ``GraspSimulator`` needs besides the object set (defaults: the paper's).

    Args:
        scene: the latent prior p(z) and the world.
        trial: the grasp trial (timing, pre-grasp, lift) and the finger controller.
        hand: the hand's dimensions.
        prior: the grasp prior's parameters.
        intrinsics: the depth camera.
        num_views: cameras on the trajectory around the workspace.
        resolution: N of the network's TSDF (40).
        fine_resolution: N of the fine TSDF (120), for collision checks and pictures.
        depth_noise: add the "dex" noise to the depth images.
        renderer: "raycast" or "pybullet" (None: the perception module's default).
    """

    scene: SceneConfig = field(default_factory=SceneConfig)
    trial: TrialConfig = field(default_factory=TrialConfig)
    hand: HandGeometry = field(default_factory=HandGeometry)
    prior: PriorConfig = field(default_factory=PriorConfig)
    intrinsics: CameraIntrinsics = field(default_factory=CameraIntrinsics)
    num_views: int = 6
    resolution: int = 40
    fine_resolution: int = 120
    depth_noise: bool = True
    renderer: str | None = None

    def __post_init__(self) -> None:
        d_prior = self.prior.clearance.pregrasp_distance
        if d_prior != self.trial.pregrasp_distance:
            raise ValueError(
                f"SimulatorConfig: the prior's clearance uses a pre-grasp distance of {d_prior} m "
                f"and the trial one of {self.trial.pregrasp_distance} m; they must agree"
            )


@dataclass
class Scene:
    """One sampled scene: the latent variables z and what the cameras make of them.

    Attributes:
        seed: the seed it was drawn from.
        latent: the latent variables z (``scene.Latent``).
        tsdf: V, float32 (N, N, N), N = 40, indexed [x, y, z] over the workspace.
        bbox: (low (3,), high (3,)) float64, the object voxels' bounding box in S (metres).
        object_pose: f(V) = (x, y, z, yaw), float32 (4,), read from the TSDF.
        depths: (V, H, W) float32 noisy depth images in metres.
        extrinsics: (V, 4, 4) float64 world -> camera transforms (OpenCV convention).
        intrinsics: the camera intrinsics.
        volume: the 40^3 ``TSDFVolume`` (point cloud, object points).
        fine_resolution: N of ``tsdf_fine``.

    ``tsdf_fine`` (float32 (120, 120, 120), the same fusion on a finer grid, for collision
    checks and pictures) is fused from the depth images on first access and cached: it costs
    several times the 40^3 fusion and the network never needs it.
    """

    seed: int
    latent: Latent
    tsdf: np.ndarray
    bbox: tuple[np.ndarray, np.ndarray]
    object_pose: np.ndarray
    depths: np.ndarray
    extrinsics: np.ndarray
    intrinsics: CameraIntrinsics
    volume: TSDFVolume
    fine_resolution: int = 120
    _fine: TSDFVolume | None = field(default=None, repr=False)

    @property
    def fine_volume(self) -> TSDFVolume:
        """The fine ``TSDFVolume`` (fused on first access)."""
        if self._fine is None:
            v = self.volume
            self._fine = tsdf_from_depth(
                self.depths,
                self.intrinsics,
                self.extrinsics,
                size=v.size,
                resolution=self.fine_resolution,
                origin=tuple(v.origin),
            )
        return self._fine

    @property
    def tsdf_fine(self) -> np.ndarray:
        """float32 (120, 120, 120) TSDF grid of the scene (see the class docstring)."""
        return self.fine_volume.grid


def check_grasps(h) -> np.ndarray:
    """Validate grasps h = (x, y, z, qw, qx, qy, qz) and return them as a new float64 (N, 7)
    array with unit quaternions; ``h`` itself is never modified.

    The copy matters: normalising the caller's array in place would change its quaternion in
    the last bits at every call (q / |q| is not idempotent in floating point), and the physics
    of a grasp trial magnifies such a change into another outcome.

    Args:
        h: array-like or tensor, shape (7,) or (N, 7).

    Raises:
        ValueError: wrong shape, a NaN or infinite entry, or a quaternion whose norm differs
            from 1 by more than ``UNIT_TOLERANCE``.
    """
    if isinstance(h, torch.Tensor):
        h = h.detach().cpu().numpy()
    arr = np.array(h, dtype=np.float64)  # a copy (see the docstring)
    if arr.ndim == 1:
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] != 7:
        raise ValueError(
            f"h must have shape (7,) or (N, 7) (x, y, z, qw, qx, qy, qz), got {np.shape(h)}"
        )
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        raise ValueError(f"h contains NaN or infinite values (rows {np.flatnonzero(bad)[:5]})")
    norms = np.linalg.norm(arr[:, 3:], axis=1)
    off = np.abs(norms - 1.0) > UNIT_TOLERANCE
    if off.any():
        i = int(np.flatnonzero(off)[0])
        raise ValueError(
            f"the quaternion h[{i}, 3:7] = {arr[i, 3:].tolist()} is not unit norm "
            f"(|q| = {norms[i]:.6f}); normalise it"
        )
    arr[:, 3:] /= norms[:, None]
    return arr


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
    """

    def __init__(
        self,
        object_set: str | os.PathLike | ObjectSet = "train",
        config: SimulatorConfig | None = None,
        arm: str | None = None,
    ) -> None:
        if arm not in (None, "ur5"):
            raise ValueError(f"arm must be None (the floating hand) or 'ur5', got {arm!r}")
        self.objects = get_object_set(object_set)
        self.config = config or SimulatorConfig()
        self.extrinsics = np.stack(
            camera_extrinsics(self.config.num_views, self.config.scene.workspace_size)
        )
        self.client = pb.connect(pb.DIRECT)
        self._trial = GraspTrial(self.client, config=self.config.trial, geometry=self.config.hand)
        self._world: World | None = None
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

        Everything (z and the depth noise) follows from ``seed``: the same seed gives the same
        scene, bit for bit.
        """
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

    def prior(self, scene: Scene) -> torch.distributions.Distribution:
        """p(h | V), event_shape (7,): uniform over the scene's object bounding box x the
        20-mode orientation mixture, truncated to the grasps that V does not rule out
        (``config.prior.kind == "feasible"``, the default) or not (``"paper"``)."""
        points = torch.as_tensor(scene.volume.object_points(), dtype=torch.float32)
        return scene_prior(
            scene.bbox[0], scene.bbox[1], points, self.config.prior, self.config.hand
        )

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

    @property
    def trial(self) -> GraspTrial:
        """The trial runner (its hand body, controller and configuration)."""
        return self._trial

    @property
    def cell(self) -> ArmCell | None:
        """The UR5 cell executing the grasps (``arm="ur5"``), or None (the floating hand)."""
        return self._cell
