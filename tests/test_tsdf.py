"""TSDF fusion: geometry of a known box, object features, seeding, and input validation."""

import numpy as np
import pytest

from simulators.grasping.perception.camera import CameraIntrinsics, camera_extrinsics
from simulators.grasping.perception.depth import RaycastRenderer, add_dex_noise, box_mesh
from simulators.grasping.perception.tsdf import TSDFVolume, tsdf_from_depth

INTR = CameraIntrinsics()
EXTS = camera_extrinsics(6)
HALF = np.array([0.05, 0.015, 0.04])  # an elongated box, 10 x 3 x 8 cm


def pose(position, yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    t = np.eye(4)
    t[:2, :2] = [[c, -s], [s, c]]
    t[:3, 3] = position
    return t


def table(yaw: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """A 0.6 m table slab, top at z = 0, slightly yawed."""
    return box_mesh([0.3, 0.3, 0.02], pose([0.004, -0.006, -0.02], yaw))


def render(meshes, intr=INTR, exts=EXTS) -> np.ndarray:
    return RaycastRenderer(meshes).render_many(intr, exts)


def signed_box_distance(points: np.ndarray, half: np.ndarray, transform: np.ndarray):
    local = (points - transform[:3, 3]) @ transform[:3, :3]
    q = np.abs(local) - half
    return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)


BOX_POSE = pose([0.06, -0.04, HALF[2]], 0.5)


@pytest.fixture(scope="module")
def box_depths():
    return render([table(), box_mesh(HALF, BOX_POSE)])


@pytest.fixture(scope="module")
def box_volume(box_depths):
    return tsdf_from_depth(box_depths, INTR, EXTS)


def test_grid_convention(box_volume):
    v = box_volume
    assert v.grid.shape == (40, 40, 40) and v.grid.dtype == np.float32
    assert v.resolution == 40 and np.isclose(v.voxel_size, 0.0075) and v.size == 0.30
    assert np.allclose(v.origin, [-0.15, -0.15, 0.0])
    assert v.grid.min() >= -1.0 and v.grid.max() <= 1.0
    # [i, j, k] = [x, y, z]: the voxel above the box's top face is free, the one below is not
    centre = BOX_POSE[:3, 3]
    i, j = ((centre[:2] - v.origin[:2]) / v.voxel_size).astype(int)
    k_top = int(2 * HALF[2] / v.voxel_size)  # voxel holding the top face z = 0.08
    assert v.grid[i, j, k_top + 1] > 0 > v.grid[i, j, k_top - 1]
    # the mirrored voxels (wrong axis order or sign) are free space
    assert v.grid[j, i, k_top - 1] > 0 and v.grid[39 - i, j, k_top - 1] > 0
    # far from any surface the workspace is free (1.0 = truncated free or unobserved)
    assert v.grid[2, 37, 30] == 1.0


def test_unobserved_voxels_are_one():
    """The core of a big box, more than a truncation behind every seen surface, is 1.0."""
    half = np.array([0.06, 0.06, 0.06])
    volume = tsdf_from_depth(render([table(), box_mesh(half, pose([0, 0, 0.06], 0.0))]), INTR, EXTS)
    core = volume.grid[20, 20, 8]  # centre (0.004, 0.004, 0.064): 5.6 cm inside
    assert core == 1.0
    assert volume.grid[20, 20, 14] < 0  # 1.1 cm below the top face: behind the surface


@pytest.mark.parametrize("resolution", [40, 120])
def test_zero_crossing_on_box_faces(box_depths, resolution):
    v = tsdf_from_depth(box_depths, INTR, EXTS, resolution=resolution)
    points = v.object_points()
    assert len(points) > 100
    dist = signed_box_distance(points, HALF, BOX_POSE)
    # every visible face (top and four sides) carries a zero crossing within a voxel of it
    local = (points - BOX_POSE[:3, 3]) @ BOX_POSE[:3, :3] / HALF
    face = np.argmax(np.abs(local), axis=1) * 2 + (
        local[np.arange(len(local)), np.argmax(np.abs(local), axis=1)] > 0
    )
    for f in [0, 1, 2, 3, 5]:  # -x, +x, -y, +y, +z (the bottom, 4, rests on the table)
        on_face = face == f
        assert on_face.sum() > 5
        assert abs(np.median(dist[on_face])) < 0.5 * v.voxel_size
    assert np.mean(np.abs(dist) < v.voxel_size) > 0.98
    assert np.median(np.abs(dist)) < 0.25 * v.voxel_size
    # projective TSDF fusion leaves a few crossings just over a voxel off, next to edges
    assert np.abs(dist).max() < 1.5 * v.voxel_size
    # all point_cloud points lie on the box or at the table top
    cloud = v.point_cloud()
    on_box = np.abs(signed_box_distance(cloud, HALF, BOX_POSE)) < 1.5 * v.voxel_size
    assert np.all(on_box | (cloud[:, 2] < v.voxel_size))


def test_bbox_within_one_voxel(box_volume):
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * HALF
    world = corners @ BOX_POSE[:3, :3].T + BOX_POSE[:3, 3]
    low, high = box_volume.object_bbox()
    assert low.shape == high.shape == (3,)
    assert np.all(np.abs(low - world.min(axis=0)) <= box_volume.voxel_size)
    assert np.all(np.abs(high - world.max(axis=0)) <= box_volume.voxel_size)


@pytest.mark.parametrize("yaw", [0.3, 1.2, -1.0, 2.6])
def test_pose_of_rotated_elongated_box(yaw):
    transform = pose([-0.03, 0.05, HALF[2]], yaw)
    intr = INTR.scaled(0.5)  # enough pixels per voxel at N = 40, four times fewer rays
    volume = tsdf_from_depth(render([table(), box_mesh(HALF, transform)], intr), intr, EXTS)
    p = volume.object_pose()
    assert p.shape == (4,) and p.dtype == np.float32
    assert -np.pi / 2 <= p[3] < np.pi / 2
    err = (p[3] - yaw + np.pi / 2) % np.pi - np.pi / 2
    assert abs(np.degrees(err)) < 3.0
    assert np.allclose(p[:2], transform[:2, 3], atol=volume.voxel_size)
    assert 0.0 < p[2] < 2 * HALF[2]


def test_same_seed_same_noisy_tsdf(box_depths):
    def noisy(seed):
        depth = add_dex_noise(box_depths, np.random.default_rng(seed))
        return depth, tsdf_from_depth(depth, INTR, EXTS).grid

    d1, g1 = noisy(7)
    d2, g2 = noisy(7)
    d3, g3 = noisy(8)
    assert np.array_equal(d1, d2) and np.array_equal(g1, g2)
    assert not np.array_equal(g1, g3)


def test_noisy_tsdf_still_finds_the_box(box_depths):
    for seed in range(3):
        depth = add_dex_noise(box_depths, np.random.default_rng(seed))
        v = tsdf_from_depth(depth, INTR, EXTS)
        low, high = v.object_bbox()
        assert np.all(low[:2] > BOX_POSE[:2, 3] - 0.07)
        assert np.all(high[:2] < BOX_POSE[:2, 3] + 0.07)
        assert np.allclose(v.object_pose()[:2], BOX_POSE[:2, 3], atol=0.015)


def test_depth_units(box_depths):
    reference = tsdf_from_depth(box_depths[:2], INTR, EXTS[:2]).grid
    in_mm = box_depths[:2] * 1000.0
    with pytest.raises(ValueError, match="millimetres"):
        tsdf_from_depth(in_mm, INTR, EXTS[:2])
    grid_mm = tsdf_from_depth(in_mm, INTR, EXTS[:2], depth_unit="mm").grid
    assert np.allclose(grid_mm, reference, atol=1e-4)
    with pytest.raises(ValueError, match="look like metres"):
        tsdf_from_depth(box_depths[:2], INTR, EXTS[:2], depth_unit="mm")
    with pytest.raises(ValueError, match="depth_unit"):
        tsdf_from_depth(box_depths[:2], INTR, EXTS[:2], depth_unit="cm")


def test_bad_depth_values(box_depths):
    for value, message in [(np.nan, "NaN"), (np.inf, "infinite"), (-0.1, "negative")]:
        bad = box_depths[:2].copy()
        bad[1, 10, 10] = value
        with pytest.raises(ValueError, match=message) as info:
            tsdf_from_depth(bad, INTR, EXTS[:2])
        assert "depths[1]" in str(info.value)
    zeros = box_depths[:2].copy()
    zeros[:, :100] = 0.0  # no measurement is fine
    tsdf_from_depth(zeros, INTR, EXTS[:2])


def test_shape_errors(box_depths):
    two = box_depths[:2]
    with pytest.raises(ValueError, match="intrinsics"):
        tsdf_from_depth(two, np.eye(2), EXTS[:2])
    with pytest.raises(ValueError, match="320 x 240"):
        tsdf_from_depth(two, INTR.scaled(0.5), EXTS[:2])
    with pytest.raises(ValueError, match=r"\(V, 4, 4\)"):
        tsdf_from_depth(two, INTR, np.stack(EXTS[:2])[:, :3])
    with pytest.raises(ValueError, match="2 depth images but 3 extrinsics"):
        tsdf_from_depth(two, INTR, EXTS[:3])
    with pytest.raises(ValueError, match=r"\(V, H, W\)"):
        tsdf_from_depth(two[None], INTR, EXTS[:2])
    with pytest.raises(ValueError, match="same shape"):
        tsdf_from_depth([two[0], two[1][:-1]], INTR, EXTS[:2])
    with pytest.raises(ValueError, match="origin"):
        tsdf_from_depth(two, INTR, EXTS[:2], origin=(0.0, 0.0))
    # a (3, 3) matrix K works like the dataclass
    grid_k = tsdf_from_depth(two, INTR.as_matrix(), EXTS[:2]).grid
    assert np.array_equal(grid_k, tsdf_from_depth(two, INTR, EXTS[:2]).grid)


def test_from_grid_validation(box_volume):
    grid = box_volume.grid.copy()
    same = TSDFVolume.from_grid(grid, 0.30, (-0.15, -0.15, 0.0))
    assert np.array_equal(same.object_bbox()[0], box_volume.object_bbox()[0])
    grid[3, 4, 5] = np.nan
    with pytest.raises(ValueError, match="grid has 1 NaN"):
        TSDFVolume.from_grid(grid, 0.30, (-0.15, -0.15, 0.0))
    with pytest.raises(ValueError, match=r"\(N, N, N\)"):
        TSDFVolume.from_grid(np.ones((40, 40, 39), np.float32))
    with pytest.raises(ValueError, match=r"\[-1, 1\]"):
        TSDFVolume.from_grid(np.full((8, 8, 8), 3.0))
    with pytest.raises(ValueError, match="origin"):
        TSDFVolume.from_grid(np.ones((8, 8, 8)), 0.3, (0.0, 0.0))


def test_empty_scene_has_no_object():
    volume = tsdf_from_depth(render([table()], INTR.scaled(0.5)), INTR.scaled(0.5), EXTS)
    assert len(volume.object_points()) == 0
    with pytest.raises(ValueError, match="no object"):
        volume.object_bbox()
    with pytest.raises(ValueError, match="no object"):
        volume.object_pose()


def test_plot_tsdf_slices(box_volume, tmp_path):
    from simulators.grasping.vis import plot_tsdf_slices

    path = plot_tsdf_slices(box_volume, tmp_path / "tsdf.png")
    assert path.exists() and path.stat().st_size > 10_000
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
