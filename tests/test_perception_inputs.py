"""Bad inputs to the perception stage raise a ValueError that names the problem."""

import json

import numpy as np
import pytest

from simulators.grasping.perception.camera import CameraIntrinsics, camera_extrinsics, look_at
from simulators.grasping.perception.depth import (
    add_dex_noise,
    box_mesh,
    render_depths,
    transform_mesh,
)
from simulators.grasping.perception.folder import read_depth_folder, write_depth_folder
from simulators.grasping.perception.tsdf import TSDFVolume, _as_intrinsics, tsdf_from_depth
from simulators.grasping.vis.render import render_rgb
from simulators.grasping.vis.tsdf import plot_grasp_on_tsdf


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"width": 640.5}, "width must be a whole number"),
        ({"height": "480"}, "height must be a whole number"),
        ({"fx": float("inf")}, "fx and fy must be positive and finite"),
        ({"cx": float("nan")}, "cx and cy must be finite"),
        ({"cy": float("inf")}, "cx and cy must be finite"),
    ],
)
def test_intrinsics_refuse_fractional_sizes_and_non_finite_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        CameraIntrinsics(**kwargs)


def test_intrinsics_still_accept_whole_floats_and_the_defaults():
    assert CameraIntrinsics(width=640.0).width == 640.0
    assert CameraIntrinsics().scaled(0.5).width == 320


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"theta": float("nan")}, "theta must be finite"),
        ({"arc": float("inf")}, "arc must be finite"),
        ({"workspace_size": float("nan")}, "workspace_size"),
        ({"radius": float("inf")}, "radius"),
        ({"num_views": 2.5}, "num_views"),
        ({"target": (0.0, float("nan"), 0.1)}, "look_at: eye"),
    ],
)
def test_camera_extrinsics_refuse_non_finite_geometry(kwargs, match):
    with pytest.raises(ValueError, match=match):
        camera_extrinsics(**kwargs)


def test_look_at_refuses_bad_points():
    with pytest.raises(ValueError, match="eye must be 3 finite"):
        look_at([1.0, 0.0], [0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="up must not be the zero vector"):
        look_at([1.0, 0.0, 1.0], [0.0, 0.0, 0.0], up=[0.0, 0.0, 0.0])


def test_camera_extrinsics_unchanged_for_valid_input():
    e = camera_extrinsics(6)
    assert len(e) == 6 and np.allclose(e[0][:3, :3] @ e[0][:3, :3].T, np.eye(3))


@pytest.mark.parametrize("value", [np.nan, -0.1, np.inf])
def test_dex_noise_refuses_non_finite_or_negative_depth(value):
    depth = np.full((8, 8), 0.5, np.float32)
    depth[3, 3] = value
    with pytest.raises(ValueError, match="finite and >= 0"):
        add_dex_noise(depth, np.random.default_rng(0))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"field_downsample": 0}, "field_downsample"),
        ({"field_downsample": -4}, "field_downsample"),
        ({"field_probability": 1.5}, "field_probability"),
        ({"gamma_shape": 0.0}, "gamma_shape"),
        ({"gamma_scale": float("nan")}, "gamma_scale"),
        ({"field_sigma": -0.005}, "field_sigma"),
    ],
)
def test_dex_noise_refuses_bad_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        add_dex_noise(np.full((8, 8), 0.5), np.random.default_rng(0), **kwargs)


def test_dex_noise_of_a_stack_equals_the_images_one_by_one():
    depth = np.random.default_rng(1).uniform(0.0, 1.0, (3, 16, 16))
    stacked = add_dex_noise(depth, np.random.default_rng(7))
    rng = np.random.default_rng(7)
    assert np.array_equal(stacked, np.stack([add_dex_noise(d, rng) for d in depth]))


def test_meshes_and_render_inputs_are_checked():
    with pytest.raises(ValueError, match="half_extents"):
        box_mesh([0.1, -0.1, 0.1])
    with pytest.raises(ValueError, match="half_extents"):
        box_mesh([0.1, 0.1])
    with pytest.raises(ValueError, match="vertices must have shape"):
        transform_mesh(np.zeros((4, 2)), np.zeros((0, 3)))
    with pytest.raises(ValueError, match="transform must be a finite"):
        transform_mesh(np.zeros((4, 3)), np.zeros((0, 3)), np.full((4, 4), np.nan))
    with pytest.raises(ValueError, match="extrinsics is empty"):
        render_depths(CameraIntrinsics(), [], meshes=[box_mesh([0.1, 0.1, 0.1])])


def test_a_matrix_k_with_skew_or_a_wrong_last_row_is_refused():
    k = CameraIntrinsics().as_matrix()
    assert _as_intrinsics(k, 480, 640) == CameraIntrinsics()
    skewed = k.copy()
    skewed[0, 1] = 2.0
    with pytest.raises(ValueError, match="no skew"):
        _as_intrinsics(skewed, 480, 640)
    with pytest.raises(ValueError, match="last row"):
        _as_intrinsics(2.0 * k, 480, 640)


def _depths():
    return np.full((1, 4, 4), 0.5, np.float32), CameraIntrinsics(4, 4, 4.0, 4.0, 1.5, 1.5)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"max_depth": 0.0}, "max_depth"),
        ({"max_depth": float("nan")}, "max_depth"),
        ({"resolution": 40.5}, "resolution must be an integer"),
        ({"size": float("inf")}, "size must be finite"),
    ],
)
def test_tsdf_from_depth_refuses_bad_options(kwargs, match):
    depths, intr = _depths()
    with pytest.raises(ValueError, match=match):
        tsdf_from_depth(depths, intr, np.eye(4)[None], **kwargs)


def test_tsdf_volume_refuses_non_finite_table_height_and_min_height():
    grid = np.ones((4, 4, 4), np.float32)
    with pytest.raises(ValueError, match="table_height"):
        TSDFVolume(grid, table_height=float("nan"))
    with pytest.raises(ValueError, match="min_height"):
        TSDFVolume(grid).object_points(min_height=float("nan"))


def test_write_depth_folder_refuses_unknown_units_and_bad_depths(tmp_path):
    depths, intr = _depths()
    with pytest.raises(ValueError, match="depth_unit"):
        write_depth_folder(tmp_path / "a", depths, intr, np.eye(4)[None], depth_unit="MM")
    bad = depths.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        write_depth_folder(tmp_path / "b", bad, intr, np.eye(4)[None], depth_unit="mm")
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def _edit_cameras(folder, edit):
    meta = json.loads((folder / "cameras.json").read_text())
    edit(meta)
    (folder / "cameras.json").write_text(json.dumps(meta))


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda m: m["views"][0].update(extrinsic=[[1, 0, 0, 0], [0, 1, 0]]),
         r"views\[0\]: extrinsic must be a \(4, 4\) array of numbers"),
        (lambda m: m["views"][0].update(extrinsic=[["a"] * 4] * 4),
         r"views\[0\]: extrinsic must be a \(4, 4\) array of numbers"),
        (lambda m: m["views"][0].update(extrinsic=(2.0 * np.eye(4)).tolist()),
         r"views\[0\]: extrinsic: the rotation block"),
        (lambda m: m["workspace"].update(size=-0.3), "workspace size must be > 0"),
        (lambda m: m["workspace"].update(size="big"), "workspace is malformed"),
        (lambda m: m["workspace"].update(origin=[0.0, 0.0]), "origin must be 3 finite numbers"),
    ],
)  # fmt: skip
def test_read_depth_folder_names_a_malformed_camera_or_workspace(tmp_path, edit, match):
    depths, intr = _depths()
    folder = write_depth_folder(tmp_path / "views", depths, intr, np.eye(4)[None])
    assert read_depth_folder(folder)["extrinsics"].shape == (1, 4, 4)
    _edit_cameras(folder, edit)
    with pytest.raises(ValueError, match=match):
        read_depth_folder(folder)


def test_the_grasp_picture_refuses_a_bad_grasp(tmp_path):
    grid = np.ones((40, 40, 40), np.float32)
    grid[18:22, 18:22, 1:6] = -0.5  # a small block on the table
    volume = TSDFVolume.from_grid(grid)
    good = np.array([0.15, 0.15, 0.05, 1.0, 0.0, 0.0, 0.0])
    assert plot_grasp_on_tsdf(volume, good, tmp_path / "ok.png").is_file()
    bad_grasps = [
        (good[:6], "shape"),
        (np.r_[good[:3], 2.0, 0.0, 0.0, 0.0], "unit"),
        (np.r_[np.nan, good[1:]], "NaN"),
        (np.stack([good, good]), "one grasp"),
    ]
    for bad, match in bad_grasps:
        with pytest.raises(ValueError, match=match):
            plot_grasp_on_tsdf(volume, bad, tmp_path / "bad.png")
    assert not (tmp_path / "bad.png").exists()


def test_render_rgb_refuses_bad_sizes_fields_of_view_and_cameras():
    import pybullet as pb

    client = pb.connect(pb.DIRECT)
    try:
        eye, target = [0.5, -0.5, 0.5], [0.0, 0.0, 0.0]
        assert render_rgb(client, eye, target, 8, 6).shape == (6, 8, 3)
        for kwargs, match in [({"width": 0}, "width must be a positive integer"),
                              ({"height": 4.5}, "height must be a positive integer"),
                              ({"fov": 180.0}, "fov must be in"),
                              ({"eye": [0.0, 0.0]}, "eye must be 3 finite numbers"),
                              ({"target": [0.0, np.nan, 0.0]}, "target must be 3 finite"),
                              ({"eye": [0.0, 0.0, 1.0]}, "looks straight along z")]:  # fmt: skip
            args = {"eye": eye, "target": target, "width": 8, "height": 6, **kwargs}
            with pytest.raises(ValueError, match=match):
                render_rgb(client, **args)
    finally:
        pb.disconnect(client)
