r"""The scene's latent variables z and the PyBullet world they describe.

The paper's prior p(z) (section "Data generation"), in the workspace frame S (z up, nominal table
top at z = 0, workspace cube [-l/2, l/2]^2 x [0, l], l = 0.30 m):

- object mesh: uniform over the object set;
- table pose T in S: (x, y) ~ N(0, sigma^2 I), sigma = 0.008 m; yaw ~ U(-5, 5) degrees; the table
  top stays at z = 0;
- object pose O in T: (x, y) ~ U(-l/2, l/2)^2, yaw ~ U(0, 2 pi), resting on the table top;
- final grip torque tau ~ U(35, 40) (the hand's controller maps it onto its actuators);
- lateral friction mu ~ U(1, 2); spinning friction gamma = eta mu, eta ~ N(0.002, 0.0001^2);
- mass m = rho vol(mesh) with the density rho ~ U(rho_low, rho_high) (500 kg/m^3 fixed by
  default; the paper does not randomise the mass).

Deviation, documented and switchable (``SceneConfig.keep_inside_workspace``): read literally,
U(-l/2, l/2) puts half of the objects partly outside the workspace (and outside the TSDF). By
default the object position is drawn from U(-l/2, l/2)^2 *conditioned* on the object's
footprint (the disc of its xy radius about its origin) lying inside the workspace square with
``workspace_margin`` to spare, by rejection; the accepted law is uniform on that region.

Everything is drawn from one integer seed, in a fixed order, and recorded on the
:class:`Latent`; ``sample_latent(seed, ...)`` is reproducible.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import pybullet as pb

from simulators.grasping.world.meshes import hull_mesh
from simulators.grasping.world.objects import (
    ObjectSet,
    ObjectSpec,
    load_object,
    object_pose_in_world,
    world_mesh,
)
from simulators.grasping.world.primitives import box_points

__all__ = ["SceneConfig", "Latent", "sample_latent", "World"]

Mesh = tuple[np.ndarray, np.ndarray]


@dataclass(frozen=True)
class SceneConfig:
    """Parameters of p(z) and of the world (defaults: the paper's; lengths in metres).

    Args:
        workspace_size: side l of the workspace cube.
        table_xy_std: standard deviation of the table's x and y.
        table_yaw_deg: range of the table's yaw, degrees.
        object_yaw: range of the object's yaw on the table, radians.
        keep_inside_workspace: condition the object's position on its footprint lying inside
            the workspace (see the module docstring); False gives the literal U(-l/2, l/2).
        workspace_margin: clearance between the footprint and the workspace's side walls.
        tau: range of the final grip torque tau.
        lateral_friction: range of mu.
        eta_mean, eta_std: eta ~ N(eta_mean, eta_std^2), spinning friction eta * mu.
        density: range of the density in kg/m^3 (equal ends: a fixed density).
        table_size: extents of the table box; its top is at z = 0.
        table_lateral_friction: the table's coefficient (Bullet multiplies the two bodies'
            coefficients, so 1.0 makes mu the object-table friction).
        gravity: magnitude of the gravity along -z, m/s^2.
        rest_clearance: height of the mesh's lowest point above the table top: PyBullet pads
            convex hulls with a 1 mm collision margin, so an object put at 1 mm neither sinks
            nor pops up (the meshes for the cameras use the same pose).
        max_position_tries: rejection-sampling budget for the object position.
    """

    workspace_size: float = 0.30
    table_xy_std: float = 0.008
    table_yaw_deg: tuple[float, float] = (-5.0, 5.0)
    object_yaw: tuple[float, float] = (0.0, 2.0 * math.pi)
    keep_inside_workspace: bool = True
    workspace_margin: float = 0.01
    tau: tuple[float, float] = (35.0, 40.0)
    lateral_friction: tuple[float, float] = (1.0, 2.0)
    eta_mean: float = 0.002
    eta_std: float = 0.0001
    density: tuple[float, float] = (500.0, 500.0)
    table_size: tuple[float, float, float] = (0.6, 0.6, 0.05)
    table_lateral_friction: float = 1.0
    gravity: float = 9.81
    rest_clearance: float = 0.001
    max_position_tries: int = 10_000

    def __post_init__(self) -> None:
        for name in ("tau", "lateral_friction", "density", "table_yaw_deg", "object_yaw"):
            low, high = getattr(self, name)
            if not low <= high:
                raise ValueError(
                    f"SceneConfig.{name} must be (low, high) with low <= high, got {(low, high)}"
                )
        if self.workspace_size <= 0 or self.table_xy_std < 0 or self.eta_std < 0:
            raise ValueError("SceneConfig: workspace_size must be > 0 and the stds >= 0")


@dataclass(frozen=True)
class Latent:
    """One draw of the latent variables z (lengths in metres, angles in radians).

    Attributes:
        seed: the integer seed everything was drawn from.
        object_index: the object's index in its set.
        object_name: the object's name.
        table_xy: the table's position (x, y) in S.
        table_yaw: the table's yaw about z in S.
        object_xy: the object's position (x, y) relative to the table frame T.
        object_yaw: the object's yaw relative to T.
        tau: final grip torque (N m, the paper's tau).
        lateral_friction: mu.
        eta: the ratio of spinning to lateral friction.
        spinning_friction: eta * mu.
        density: the object's density (kg/m^3).
        mass: the object's mass (kg), density times mesh volume.
    """

    seed: int
    object_index: int
    object_name: str
    table_xy: tuple[float, float]
    table_yaw: float
    object_xy: tuple[float, float]
    object_yaw: float
    tau: float
    lateral_friction: float
    eta: float
    spinning_friction: float
    density: float
    mass: float

    def object_position(self) -> np.ndarray:
        """World position (3,) of the object frame's origin (its bottom centre) on z = 0.

        ``World`` raises it by ``SceneConfig.rest_clearance`` (1 mm) for PyBullet's margin.
        """
        rot, trans = object_pose_in_world([*self.table_xy, 0.0], self.table_yaw)
        return trans + rot @ np.array([*self.object_xy, 0.0])

    def object_world_yaw(self) -> float:
        """Yaw of the object frame in S: table yaw + object yaw, in [0, 2 pi)."""
        return float((self.table_yaw + self.object_yaw) % (2.0 * math.pi))

    def as_dict(self) -> dict:
        """The fields as a plain dict (for JSON)."""
        return asdict(self)


def sample_latent(
    rng_or_seed: int | np.random.Generator,
    object_set: ObjectSet,
    config: SceneConfig | None = None,
) -> Latent:
    """Draw z ~ p(z) (module docstring) from a seed, or from a seed drawn from a generator."""
    config = config or SceneConfig()
    if isinstance(rng_or_seed, np.random.Generator):
        seed = int(rng_or_seed.integers(2**63 - 1))
    elif isinstance(rng_or_seed, int | np.integer) and not isinstance(rng_or_seed, bool):
        seed = int(rng_or_seed)
    else:
        raise ValueError(f"rng_or_seed must be an int or a numpy Generator, got {rng_or_seed!r}")
    if len(object_set) == 0:
        raise ValueError("object_set is empty")
    rng = np.random.default_rng(seed)
    index = object_set.sample_index(rng)
    spec = object_set[index]
    table_xy = rng.normal(0.0, config.table_xy_std, size=2)
    table_yaw = math.radians(rng.uniform(*config.table_yaw_deg))
    object_yaw = rng.uniform(*config.object_yaw)
    tau = rng.uniform(*config.tau)
    mu = rng.uniform(*config.lateral_friction)
    eta = rng.normal(config.eta_mean, config.eta_std)
    density = rng.uniform(*config.density)
    object_xy = _object_xy(rng, spec, table_xy, table_yaw, config)
    return Latent(
        seed=seed,
        object_index=index,
        object_name=spec.name,
        table_xy=(float(table_xy[0]), float(table_xy[1])),
        table_yaw=float(table_yaw),
        object_xy=(float(object_xy[0]), float(object_xy[1])),
        object_yaw=float(object_yaw),
        tau=float(tau),
        lateral_friction=float(mu),
        eta=float(eta),
        spinning_friction=float(eta * mu),
        density=float(density),
        mass=spec.mass(density),
    )


def _object_xy(
    rng: np.random.Generator,
    spec: ObjectSpec,
    table_xy: np.ndarray,
    table_yaw: float,
    config: SceneConfig,
) -> np.ndarray:
    half = config.workspace_size / 2.0
    if not config.keep_inside_workspace:
        return rng.uniform(-half, half, size=2)
    bound = half - spec.xy_radius - config.workspace_margin
    if bound <= 0:
        raise ValueError(
            f"object {spec.name!r} (xy radius {spec.xy_radius:.3f} m) does not fit "
            f"in the workspace of side {config.workspace_size} m"
        )
    c, s = math.cos(table_yaw), math.sin(table_yaw)
    for _ in range(config.max_position_tries):
        xy = rng.uniform(-half, half, size=2)
        world = table_xy + np.array([c * xy[0] - s * xy[1], s * xy[0] + c * xy[1]])
        if np.all(np.abs(world) <= bound):
            return xy
    raise ValueError(
        f"no position of {spec.name!r} inside the workspace after {config.max_position_tries} tries"
    )


class World:
    """The table and the object of a :class:`Latent` in a PyBullet client.

    Args:
        client_id: a connected PyBullet client (``pybullet.connect(pybullet.DIRECT)``).
        latent: the latent variables.
        objects: the object set the latent was drawn from, or the :class:`ObjectSpec` itself.
        config: the scene configuration (the latent's table and friction conventions).

    The table is a static box whose top face is z = 0; the object rests on it at the latent pose
    (its mesh's lowest point on the table top). :meth:`reset` puts the object back without
    rebuilding anything.
    """

    def __init__(
        self,
        client_id: int,
        latent: Latent,
        objects: ObjectSet | ObjectSpec,
        config: SceneConfig | None = None,
    ) -> None:
        self.client_id = int(client_id)
        self.latent = latent
        self.config = config or SceneConfig()
        self.spec = objects if isinstance(objects, ObjectSpec) else objects[latent.object_index]
        if self.spec.name != latent.object_name:
            raise ValueError(
                f"latent is for object {latent.object_name!r}, the set gives {self.spec.name!r}"
            )
        pb.setGravity(0.0, 0.0, -self.config.gravity, physicsClientId=self.client_id)
        self.table_id = self._build_table()
        self.object_position = latent.object_position()
        lowest = float(self.spec.vertices[:, 2].min())  # 0 by the object-frame convention
        self.object_position[2] = self.config.rest_clearance - lowest  # table top: z = 0
        self.object_yaw = latent.object_world_yaw()
        self.object_id = load_object(
            self.client_id,
            self.spec,
            self.object_position,
            self.object_yaw,
            mass=latent.mass,
            lateral_friction=latent.lateral_friction,
            spinning_friction=latent.spinning_friction,
        )
        self._initial_base = pb.getBasePositionAndOrientation(
            self.object_id, physicsClientId=self.client_id
        )

    def _table_pose(self) -> tuple[list[float], list[float]]:
        x, y = self.latent.table_xy
        yaw = self.latent.table_yaw
        centre = [x, y, -self.config.table_size[2] / 2.0]
        return centre, [0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)]

    def _build_table(self) -> int:
        half = [s / 2.0 for s in self.config.table_size]
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=self.client_id)
        vis = pb.createVisualShape(
            pb.GEOM_BOX,
            halfExtents=half,
            rgbaColor=[0.6, 0.6, 0.6, 1.0],
            physicsClientId=self.client_id,
        )
        position, orientation = self._table_pose()
        table = pb.createMultiBody(
            0.0,
            col,
            vis,
            basePosition=position,
            baseOrientation=orientation,
            physicsClientId=self.client_id,
        )
        pb.changeDynamics(
            table,
            -1,
            lateralFriction=self.config.table_lateral_friction,
            spinningFriction=0.0,
            rollingFriction=0.0,
            physicsClientId=self.client_id,
        )
        return table

    def reset(self) -> None:
        """Put the object back at its initial pose, at rest (the table never moves)."""
        position, orientation = self._initial_base
        pb.resetBasePositionAndOrientation(
            self.object_id, position, orientation, physicsClientId=self.client_id
        )
        pb.resetBaseVelocity(
            self.object_id, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], physicsClientId=self.client_id
        )

    def object_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Current pose of the object frame: position (3,) and quaternion (w, x, y, z) (4,).

        PyBullet reports the centre of mass; the object frame is offset from it by
        ``spec.center_of_mass`` (object axes).
        """
        position, (x, y, z, w) = pb.getBasePositionAndOrientation(
            self.object_id, physicsClientId=self.client_id
        )
        rot = np.array(pb.getMatrixFromQuaternion([x, y, z, w])).reshape(3, 3)
        origin = np.asarray(position) - rot @ self.spec.center_of_mass
        return origin, np.array([w, x, y, z])

    def initial_object_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Initial pose of the object frame: position (3,) and quaternion (w, x, y, z) (4,)."""
        yaw = self.object_yaw
        return self.object_position.copy(), np.array([math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)])

    def meshes(self, current: bool = False) -> list[Mesh]:
        """World-frame meshes [(vertices (V, 3), faces (F, 3)), ...]: the table, then the object.

        ``current=False`` gives the latent (initial) pose, as the cameras see it; True the
        object's pose now in the simulation.
        """
        if current:
            origin, quat = self.object_pose()
            rot = np.array(pb.getMatrixFromQuaternion([*quat[1:], quat[0]])).reshape(3, 3)
            obj = (self.spec.vertices @ rot.T + origin, self.spec.faces)
        else:
            obj = world_mesh(self.spec, self.object_position, self.object_yaw)
        return [self.table_mesh(), obj]

    def table_mesh(self) -> Mesh:
        """The table box as a world-frame mesh (vertices (8, 3), faces (12, 3))."""
        vertices, faces = hull_mesh(box_points(*self.config.table_size))
        position, _ = self._table_pose()
        rot, trans = object_pose_in_world(position, self.latent.table_yaw)
        return vertices @ rot.T + trans, faces

    def remove(self) -> None:
        """Remove the table and the object from the client."""
        for body in (self.object_id, self.table_id):
            pb.removeBody(body, physicsClientId=self.client_id)
