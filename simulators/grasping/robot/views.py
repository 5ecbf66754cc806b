r"""The arm's camera trajectory: the depth views of a scene taken from the flange camera.

The "predefined trajectory" of the paper is a fixed list of joint configurations q_1..q_K; the
camera pose of view k follows by forward kinematics, T_wc^k = F(q_k) T_fc (``UR5Config.
flange_to_camera``), and the extrinsic (world -> camera) is its inverse. The list is computed
once per arm configuration, deterministically: view k's camera is asked to sit at

    eye_k = target + r (sin theta cos phi_k, sin theta sin phi_k, cos theta),

phi_k spread evenly over the arc ``phi_range`` on the robot's side of the table (the base is
at phi = pi), looking at ``target`` (the workspace centre), and IK (``UR5Arm.ik`` on the camera
link, 1 mm / 1 degree) places it there; the camera's roll about its optical axis is free, so
the rolls 0, pi/2, -pi/2 and pi are tried in turn and the first reachable one that is clear of
the table and of the arm itself is kept. The defaults (r = 0.5 m, theta = pi/5, an arc of 200
degrees) keep every view within the UR5's reach: the fixed ring of ``perception.camera``
(r = 0.6 m, the full circle) puts half of its cameras beyond the table's far side, out of
reach.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simulators.grasping.perception.camera import look_at
from simulators.grasping.robot.collision import ArmCollisionChecker
from simulators.grasping.robot.kinematics import UR5Arm

__all__ = ["ViewsConfig", "camera_configurations", "camera_extrinsics_along"]


@dataclass(frozen=True)
class ViewsConfig:
    """The arm's camera trajectory (lengths in metres, angles in radians).

    Args:
        num_views: views K.
        radius: camera distance from the target.
        theta: polar angle of the cameras from the vertical.
        phi_range: azimuth arc (start, end) of the cameras.
        target: the point looked at.
    """

    num_views: int = 6
    radius: float = 0.5
    theta: float = np.pi / 5
    phi_range: tuple[float, float] = (np.deg2rad(80.0), np.deg2rad(280.0))
    target: tuple[float, float, float] = (0.0, 0.0, 0.15)

    def __post_init__(self) -> None:
        if isinstance(self.num_views, bool) or not isinstance(self.num_views, int | np.integer):
            raise ValueError(f"ViewsConfig: num_views must be an int >= 1, got {self.num_views!r}")
        if self.num_views < 1:
            raise ValueError(f"ViewsConfig: num_views must be an int >= 1, got {self.num_views}")
        if not (np.isfinite(self.radius) and self.radius > 0):
            raise ValueError(f"ViewsConfig: radius must be finite and > 0, got {self.radius}")
        values = [self.theta, *self.phi_range, *self.target]
        if len(self.phi_range) != 2 or len(self.target) != 3 or not np.all(np.isfinite(values)):
            raise ValueError(
                "ViewsConfig: theta, phi_range (2) and target (3) must be finite numbers, got "
                f"{self.theta}, {self.phi_range}, {self.target}"
            )


def _rotation_to_quaternion(R: np.ndarray) -> np.ndarray:
    """(w, x, y, z) of a rotation matrix (Shepperd's method)."""
    t = np.trace(R)
    if t > 0:
        s = 2.0 * np.sqrt(1.0 + t)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        q = np.zeros(4)
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q = np.asarray(q, dtype=float)
    return q / np.linalg.norm(q)


def camera_configurations(
    arm: UR5Arm, config: ViewsConfig | None = None, checker: ArmCollisionChecker | None = None
) -> np.ndarray:
    """The joint configurations (K, 6) of the camera trajectory (module docstring).

    Args:
        arm: the arm.
        config: the trajectory.
        checker: if given, a configuration is kept only when it is clear of the table and of
            the arm itself (V does not exist yet when the views are taken).

    Raises:
        ValueError: a view has no IK solution at any roll (the trajectory asks too much).
    """
    cfg = config or ViewsConfig()
    target = np.asarray(cfg.target, dtype=float)
    phis = np.linspace(*cfg.phi_range, cfg.num_views)
    out = []
    for k, phi in enumerate(phis):
        eye = target + cfg.radius * np.array(
            [np.sin(cfg.theta) * np.cos(phi), np.sin(cfg.theta) * np.sin(phi), np.cos(cfg.theta)]
        )
        R_wc = look_at(eye, target)[:3, :3].T  # camera axes in the world
        for roll in (0.0, np.pi / 2, -np.pi / 2, np.pi):
            c, s = np.cos(roll), np.sin(roll)
            R = R_wc @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            result = arm.ik(eye, _rotation_to_quaternion(R), seed=k, link=arm.camera_link)
            clear = checker is None or (
                result.success and checker.clearances(result.q)[[0, 2]].min() >= 0.0
            )
            if result.success and clear:
                out.append(result.q)
                break
        else:
            raise ValueError(
                f"camera view {k} at {eye.round(3).tolist()} is out of the arm's reach"
            )
    arm.set_joints(arm.home)
    return np.array(out)


def camera_extrinsics_along(arm: UR5Arm, configurations: np.ndarray) -> np.ndarray:
    """World -> camera transforms (K, 4, 4) at the configurations (K, 6), by forward
    kinematics."""
    ext = np.stack([arm.camera_extrinsic(q) for q in np.asarray(configurations, dtype=float)])
    arm.set_joints(arm.home)
    return ext
