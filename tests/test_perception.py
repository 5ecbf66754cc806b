"""Cameras, depth rendering (pybullet and Open3D ray casting) and the dex noise model."""

import numpy as np
import pybullet
import pytest

from simulators.grasping.perception.camera import (
    CameraIntrinsics,
    camera_centre,
    camera_extrinsics,
    check_extrinsic,
    look_at,
)
from simulators.grasping.perception.depth import (
    DEFAULT_RENDERER,
    RaycastRenderer,
    add_dex_noise,
    box_mesh,
    render_depth_pybullet,
    render_depth_raycast,
    render_depths,
)


def pose(position, yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    t = np.eye(4)
    t[:2, :2] = [[c, -s], [s, c]]
    t[:3, 3] = position
    return t


def add_box(client: int, half_extents, transform: np.ndarray) -> None:
    quat = pybullet.getQuaternionFromEuler(
        [0.0, 0.0, float(np.arctan2(transform[1, 0], transform[0, 0]))]
    )
    visual = pybullet.createVisualShape(
        pybullet.GEOM_BOX, halfExtents=list(half_extents), physicsClientId=client
    )
    pybullet.createMultiBody(
        0.0, -1, visual, transform[:3, 3].tolist(), quat, physicsClientId=client
    )


@pytest.fixture(scope="module")
def scene():
    """A tilted-yaw table box and a rotated box object, in pybullet and as meshes."""
    client = pybullet.connect(pybullet.DIRECT)
    boxes = [
        ([0.3, 0.3, 0.02], pose([0.005, -0.004, -0.02], 0.06)),
        ([0.05, 0.015, 0.04], pose([0.02, -0.01, 0.04], 0.5)),
    ]
    meshes = []
    for half, t in boxes:
        add_box(client, half, t)
        meshes.append(box_mesh(half, t))
    yield client, meshes
    pybullet.disconnect(client)


def test_intrinsics_matrix_and_validation():
    intr = CameraIntrinsics()
    k = intr.as_matrix()
    assert k.shape == (3, 3) and k[0, 0] == 540 and k[0, 2] == 320 and k[1, 2] == 240
    half = intr.scaled(0.5)
    assert (half.width, half.height, half.fx) == (320, 240, 270.0)
    with pytest.raises(ValueError, match="fx"):
        CameraIntrinsics(fx=-1.0)
    with pytest.raises(ValueError, match="width"):
        CameraIntrinsics(width=0)


def test_extrinsics_look_at_workspace_centre():
    exts = camera_extrinsics(5)
    assert len(exts) == 5
    target = np.array([0.0, 0.0, 0.15])
    for ext in exts:
        check_extrinsic(ext)
        centre = camera_centre(ext)
        assert np.isclose(np.linalg.norm(centre - target), 0.6)
        assert centre[2] > 0.5  # above the table
        # the target lies on the optical axis (+z of the camera)
        tc = ext[:3, :3] @ target + ext[:3, 3]
        assert np.allclose(tc[:2], 0.0, atol=1e-9) and tc[2] > 0
        # image "down" (+y of the camera) points downwards in the world
        assert ext[1, 2] < 0
    # the workspace up to 0.24 m (twice the tallest object) is inside every image
    intr = CameraIntrinsics()
    corners = np.array([[x, y, z] for x in (-0.15, 0.15) for y in (-0.15, 0.15) for z in (0, 0.24)])
    for ext in camera_extrinsics(36):
        pc = corners @ ext[:3, :3].T + ext[:3, 3]
        uv = pc[:, :2] / pc[:, 2:] * [intr.fx, intr.fy] + [intr.cx, intr.cy]
        assert np.all((uv >= 0) & (uv < [intr.width, intr.height]))
    with pytest.raises(ValueError, match="num_views"):
        camera_extrinsics(0)


def test_check_extrinsic_errors():
    with pytest.raises(ValueError, match=r"\(4, 4\)"):
        check_extrinsic(np.eye(3))
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(ValueError, match="rotation"):
        check_extrinsic(bad)
    bad = np.eye(4)
    bad[1, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        check_extrinsic(bad)
    with pytest.raises(ValueError, match="coincide"):
        look_at(np.zeros(3), np.zeros(3))


def test_pybullet_and_raycast_depth_agree(scene):
    client, meshes = scene
    # an off-centre principal point exercises the projection's pixel-centre conventions
    intr = CameraIntrinsics(cx=300.0, cy=250.0)
    exts = camera_extrinsics(2, phi_offset=0.3)
    exts.append(look_at(np.array([0.3, 0.1, 0.5]), np.zeros(3), up=np.array([0.1, -1.0, 0.0])))
    renderer = RaycastRenderer(meshes)
    for ext in exts:
        a = render_depth_pybullet(client, intr, ext)
        b = renderer.render(intr, ext)
        assert a.shape == b.shape == (480, 640) and a.dtype == b.dtype == np.float32
        assert np.array_equal(a > 0, b > 0) or np.mean((a > 0) != (b > 0)) < 1e-3
        both = (a > 0) & (b > 0)
        assert both.mean() > 0.3
        diff = np.abs(a - b)[both]
        assert np.median(diff) < 1e-4
        assert np.mean(diff < 0.002) > 0.99
        # z-depth of the table top seen through the principal point's pixel
        assert 0.3 < np.median(b[both]) < 1.0


def test_raycast_depth_is_z_depth():
    """A camera 0.5 m above an infinite-ish floor sees depth 0.5 at every pixel."""
    floor = box_mesh([5.0, 5.0, 0.01], pose([0, 0, -0.01], 0.0))
    ext = look_at(np.array([0.0, 0.0, 0.5]), np.zeros(3), up=np.array([0.0, 1.0, 0.0]))
    depth = render_depth_raycast([floor], CameraIntrinsics(), ext)
    assert np.allclose(depth, 0.5, atol=1e-5)
    many = render_depths(CameraIntrinsics(), [ext, ext], meshes=[floor], renderer="raycast")
    assert many.shape == (2, 480, 640) and np.allclose(many, 0.5, atol=1e-5)


def test_render_depths_and_errors(scene):
    client, meshes = scene
    intr = CameraIntrinsics().scaled(0.25)
    exts = camera_extrinsics(2)
    a = render_depths(intr, exts, client_id=client, renderer="pybullet")
    b = render_depths(intr, exts, meshes=meshes, renderer="raycast")
    assert a.shape == b.shape == (2, 120, 160)
    # view i is the image of extrinsic i, and the two renderers see the same depths
    for i, ext in enumerate(exts):
        assert np.array_equal(a[i], render_depth_pybullet(client, intr, ext))
        assert np.array_equal(b[i], render_depth_raycast(meshes, intr, ext))
        both = (a[i] > 0) & (b[i] > 0)
        assert both.mean() > 0.3 and np.median(np.abs(a[i] - b[i])[both]) < 1e-3
    assert not np.array_equal(b[0], b[1])  # the views differ
    assert DEFAULT_RENDERER in ("raycast", "pybullet")
    with pytest.raises(ValueError, match="renderer"):
        render_depths(intr, exts, meshes=meshes, renderer="opengl")
    with pytest.raises(ValueError, match="needs meshes"):
        render_depths(intr, exts, renderer="raycast")
    with pytest.raises(ValueError, match=r"vertices must have shape"):
        RaycastRenderer([(np.zeros((4, 2)), np.zeros((1, 3), int))])
    with pytest.raises(ValueError, match="faces index"):
        RaycastRenderer([(np.zeros((3, 3)), np.array([[0, 1, 5]]))])


def test_dex_noise_seeded_and_new_array():
    depth = np.full((48, 64), 0.6, dtype=np.float32)
    depth[:5] = 0.0
    a = add_dex_noise(depth, np.random.default_rng(3))
    b = add_dex_noise(depth, np.random.default_rng(3))
    c = add_dex_noise(depth, np.random.default_rng(4))
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert a is not depth and np.all(depth[5:] == 0.6)  # input untouched
    assert np.all(a[:5] == 0.0) and np.all(a[5:] > 0.0)  # no measurement stays no measurement
    stacked = add_dex_noise(np.stack([depth, depth]), np.random.default_rng(3))
    assert stacked.shape == (2, 48, 64) and np.array_equal(stacked[0], a)
    with pytest.raises(ValueError, match="Generator"):
        add_dex_noise(depth, 0)


def test_dex_noise_statistics():
    rng = np.random.default_rng(0)
    depth = np.ones((40, 40), dtype=np.float32)
    # multiplicative part alone: one Gamma(1000, 0.001) factor per image
    factors = np.array(
        [add_dex_noise(depth, rng, field_probability=0.0)[0, 0] for _ in range(4000)]
    )
    assert abs(factors.mean() - 1.0) < 0.002
    assert abs(factors.std() - np.sqrt(1000) * 0.001) < 0.002
    # additive field alone: sigma 0.005 m on the coarse grid, smooth after upsampling,
    # present in about half of the images
    fields = np.stack(
        [add_dex_noise(depth, rng, gamma_scale=1e-3, gamma_shape=1e3) for _ in range(400)]
    )
    residual = fields - fields[:, :1, :1]  # remove the per-image factor (constant per image)
    has_field = np.abs(residual).max(axis=(1, 2)) > 1e-6
    assert 0.4 < has_field.mean() < 0.6
    field = fields[has_field] - fields[has_field].mean(axis=(1, 2), keepdims=True)
    assert 0.002 < field.std() < 0.006
    # neighbouring pixels are strongly correlated (drawn at a quarter of the resolution)
    corr = np.corrcoef(field[:, :, :-1].ravel(), field[:, :, 1:].ravel())[0, 1]
    assert corr > 0.8


def test_perception_reexports():
    from simulators.grasping import perception

    for name in perception.__all__:
        assert hasattr(perception, name), name
    assert perception.tsdf_from_depth.__module__ == "simulators.grasping.perception.tsdf"
