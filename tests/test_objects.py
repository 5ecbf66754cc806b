"""Object sets: procedural splits, mesh quantities, third-party and user meshes, PyBullet bodies."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pybullet as pb
import pytest

from simulators.grasping.world import meshes
from simulators.grasping.world.meshes import hull_mesh, is_closed_mesh, mesh_volume
from simulators.grasping.world.objects import (
    ObjectFileError,
    ObjectSet,
    fit_to_hand,
    folder_files,
    load_object,
    object_set,
    object_set_names,
    world_mesh,
)
from simulators.grasping.world.primitives import (
    CYLINDER_SIDES,
    box_points,
    cylinder_points,
    sphere_points,
)
from simulators.grasping.world.procedural import FAMILIES


@pytest.fixture(scope="module")
def client():
    cid = pb.connect(pb.DIRECT)
    yield cid
    pb.disconnect(cid)


def _digest(spec) -> str:
    return hashlib.sha1(np.round(spec.vertices, 9).tobytes()).hexdigest()


def test_splits_are_disjoint_and_reproducible():
    train, val, test = (object_set(s, size=100) for s in ("train", "val", "test"))
    digests = [{_digest(s) for s in split} for split in (train, val, test)]
    assert all(len(d) == 100 for d in digests)
    assert not (digests[0] & digests[1]) and not (digests[0] & digests[2])
    assert not (digests[1] & digests[2])
    rng = np.random.default_rng(0)
    assert train.sample(rng).name.startswith("train/")
    with pytest.raises(IndexError, match="out of range"):
        train[100]
    assert train[-1] is train[99]
    again = object_set("train", size=100)
    assert np.array_equal(again[17].vertices, train[17].vertices)
    assert len(object_set("train")) == 1000 and len(object_set("val")) == 100


def test_procedural_objects_fit_the_hand_and_rest_in_the_object_frame():
    train = object_set("train", size=300)
    families = set()
    for spec in train:
        ext = spec.extents
        assert 0.03 - 1e-9 <= ext.max() <= 0.12 + 1e-9, (spec.name, ext)
        assert ext.min() <= 0.09 + 1e-9, (spec.name, ext)
        assert spec.vertices[:, 2].min() == pytest.approx(0.0, abs=1e-12)
        low, high = spec.vertices[:, :2].min(0), spec.vertices[:, :2].max(0)
        np.testing.assert_allclose(low, -high, atol=1e-12)
        families.add(spec.source.split(":")[1])
    assert families == set(FAMILIES)


def test_meshes_are_closed_with_outward_normals():
    for spec in object_set("val"):
        assert is_closed_mesh(spec.faces), spec.name
        assert mesh_volume(spec.vertices, spec.faces) > 0, spec.name
        assert spec.volume > 0 and spec.mass(500.0) == pytest.approx(500.0 * spec.volume)
        assert spec.is_convex == (len(spec.parts) == 0)
    reversed_faces = object_set("val")[0].faces[:, ::-1]
    assert mesh_volume(object_set("val")[0].vertices, reversed_faces) < 0


def test_volumes_match_closed_forms():
    v, f = hull_mesh(box_points(0.03, 0.05, 0.07))
    assert mesh_volume(v, f) == pytest.approx(0.03 * 0.05 * 0.07, rel=1e-9)
    r, h, n = 0.02, 0.08, CYLINDER_SIDES
    v, f = hull_mesh(cylinder_points(r, h))
    assert mesh_volume(v, f) == pytest.approx(
        0.5 * n * r**2 * math.sin(2 * math.pi / n) * h, rel=1e-9
    )
    v, f = hull_mesh(sphere_points(0.04, rings=30, sides=60))
    exact = 4.0 / 3.0 * math.pi * 0.04**3
    assert 0.98 * exact < mesh_volume(v, f) < exact


def test_center_of_mass_and_inertia_of_a_box():
    v, f = hull_mesh(box_points(0.02, 0.04, 0.06) + [0.1, 0.2, 0.3])
    com = meshes.mesh_center_of_mass(v, f)
    np.testing.assert_allclose(com, [0.1, 0.2, 0.3], atol=1e-12)
    inertia = meshes.mesh_inertia(v, f, com)
    a, b, c = 0.02, 0.04, 0.06
    np.testing.assert_allclose(
        np.diag(inertia),
        [(b * b + c * c) / 12, (a * a + c * c) / 12, (a * a + b * b) / 12],
        rtol=1e-9,
    )


def test_unknown_set_and_missing_paths(tmp_path):
    with pytest.raises(ValueError, match="train"):
        object_set("kitchen")
    for name in ("train", "pybullet:objects"):  # a scale is a folder's: never dropped silently
        with pytest.raises(ValueError, match=f"the set '{name}' has its own sizes.*0.001"):
            object_set(name, scale=0.001)
    assert len(object_set("test", scale=1.0)) == 100
    with pytest.raises(FileNotFoundError, match="no_such_dir"):
        object_set(str(tmp_path / "no_such_dir"))
    with pytest.raises(FileNotFoundError, match="missing.obj"):
        meshes.read_object_file(tmp_path / "missing.obj")
    (tmp_path / "empty.obj").write_text("# nothing\n")
    with pytest.raises(ValueError, match="empty.obj"):
        meshes.read_object_file(tmp_path / "empty.obj")
    (tmp_path / "nan.obj").write_text("v nan 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\n")
    with pytest.raises(ValueError, match="NaN"):
        meshes.read_object_file(tmp_path / "nan.obj")
    (tmp_path / "bad.urdf").write_text(
        '<robot name="r"><link name="l"><visual><geometry><mesh filename="gone.obj"/>'
        "</geometry></visual></link></robot>"
    )
    with pytest.raises(FileNotFoundError, match="gone.obj"):
        meshes.read_object_file(tmp_path / "bad.urdf")
    flat = tmp_path / "flat" / "flat.obj"
    flat.parent.mkdir()
    flat.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\nf 1 3 2\nf 2 3 4\n")
    with pytest.raises(ObjectFileError, match=r"flat\.obj.*degenerate"):
        object_set(str(flat.parent))  # checked when opened, not when first used
    assert "pybullet:objects" in object_set_names()


def test_pybullet_data_objects_load(client):
    objects = object_set("pybullet:objects")
    assert len(objects) >= 5
    names = [objects[i].name for i in range(len(objects))]
    assert any("duck" in n for n in names) and any("mug" in n for n in names)
    duck = objects[[i for i, n in enumerate(names) if "duck" in n][0]]
    assert not duck.is_convex and len(duck.parts) > 1
    assert duck.extents.max() <= 0.12 + 1e-9
    body = load_object(
        client, duck, [0.3, 0.0, 0.0], 0.4, mass=0.1, lateral_friction=1.5, spinning_friction=0.003
    )
    pb.performCollisionDetection(physicsClientId=client)
    hit = pb.rayTest([0.3, 0.0, 1.0], [0.3, 0.0, -1.0], physicsClientId=client)[0]
    assert hit[0] == body
    info = pb.getDynamicsInfo(body, -1, physicsClientId=client)
    assert info[0] == pytest.approx(0.1) and info[1] == pytest.approx(1.5)
    pb.removeBody(body, physicsClientId=client)
    urdfs = object_set("pybullet:random_urdfs")
    assert 990 <= len(urdfs) <= 1000  # broken shipped meshes are left out
    blob = urdfs[0]
    assert blob.extents.max() <= 0.12 + 1e-9 and blob.extents.min() <= 0.09 + 1e-9


def test_user_folder_with_obj_stl_and_concave_mesh(tmp_path, client, monkeypatch):
    monkeypatch.setenv("SBI_GRASP_CACHE", str(tmp_path / "cache"))  # run VHACD, not the cache
    v, f = hull_mesh(box_points(40.0, 60.0, 20.0))  # millimetres
    meshes.write_obj(tmp_path / "a_box.obj", v, f)
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(f))
    mesh.compute_triangle_normals()
    o3d.io.write_triangle_mesh(str(tmp_path / "b_box.stl"), mesh)
    # an L-shaped prism as one concave mesh: decomposed by VHACD when loaded
    outline = np.array([[0, 0], [80, 0], [80, 25], [25, 25], [25, 80], [0, 80]], float)
    bottom, top = np.c_[outline, np.zeros(6)], np.c_[outline, np.full(6, 30.0)]
    verts = np.concatenate([bottom, top])
    tris = [[0, 1, 2], [0, 2, 3], [0, 3, 5], [3, 4, 5]]  # counter-clockwise seen from above
    faces = [[a, c, b] for a, b, c in tris] + [[a + 6, b + 6, c + 6] for a, b, c in tris]
    for k in range(6):
        n = (k + 1) % 6
        faces += [[k, n, n + 6], [k, n + 6, k + 6]]
    faces = np.array(faces)
    assert mesh_volume(verts, faces) > 0 and is_closed_mesh(faces)
    meshes.write_obj(tmp_path / "c_ell.obj", verts, faces)
    folder = object_set(str(tmp_path), scale=0.001)
    assert isinstance(folder, ObjectSet) and len(folder) == 3
    box, stl, ell = folder[0], folder[1], folder[2]
    np.testing.assert_allclose(np.sort(box.extents), [0.02, 0.04, 0.06], atol=1e-9)
    np.testing.assert_allclose(np.sort(stl.extents), [0.02, 0.04, 0.06], atol=1e-6)
    assert box.is_convex and not ell.is_convex
    assert ell.volume == pytest.approx((80 * 80 - 55 * 55) * 30 * 1e-9, rel=1e-6)
    body = load_object(client, ell, [0.0, 0.0, 0.0], 0.0, 0.1, 1.0, 0.002)
    pb.performCollisionDetection(physicsClientId=client)
    # the notch of the L is empty, an arm is solid
    c = ell.vertices[:, :2].min(0)
    inside_notch = c + [0.06, 0.06]
    hit = pb.rayTest([*inside_notch, 1.0], [*inside_notch, 0.005], physicsClientId=client)[0]
    assert hit[0] == -1
    arm = c + [0.06, 0.01]
    assert pb.rayTest([*arm, 1.0], [*arm, 0.005], physicsClientId=client)[0][0] == body
    pb.removeBody(body, physicsClientId=client)


def test_world_mesh_places_and_turns_the_object():
    spec = object_set("test")[3]
    v, f = world_mesh(spec, [0.05, -0.02, 0.001], math.pi / 2)
    assert f is spec.faces
    expected = spec.vertices @ np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]]).T + [0.05, -0.02, 0.001]
    np.testing.assert_allclose(v, expected, atol=1e-12)


def test_fit_to_hand():
    assert fit_to_hand(np.array([[0, 0, 0], [0.05, 0.04, 0.03]])) == 1.0
    assert fit_to_hand(np.array([[0, 0, 0], [0.24, 0.05, 0.03]])) == pytest.approx(0.5)
    assert fit_to_hand(np.array([[0, 0, 0], [0.1, 0.1, 0.1]])) == pytest.approx(0.9)


def _copy_pybullet_layout(root):
    """A folder laid out like pybullet_data: URDFs beside (or above) the meshes they reference."""
    import shutil

    data = meshes.pybullet_data_path()
    for name in ("duck_vhacd.urdf", "duck.obj", "duck_vhacd.obj"):
        shutil.copy(data / name, root / name)
    shutil.copytree(data / "objects", root / "objects")  # mug.urdf, mug.obj, mug_col.obj
    for i in ("000", "001"):
        shutil.copytree(data / "random_urdfs" / i, root / "random_urdfs" / i)
    v, f = hull_mesh(box_points(0.04, 0.05, 0.06))
    meshes.write_obj(root / "loose_box.obj", v, f)  # no URDF references it: an object


def test_pybullet_data_style_folder_gives_one_object_per_urdf(tmp_path):
    _copy_pybullet_layout(tmp_path)
    labels = [f.relative_to(tmp_path).as_posix() for f in folder_files(tmp_path)]
    assert labels == [
        "duck_vhacd.urdf",
        "loose_box.obj",
        "objects/mug.urdf",
        "random_urdfs/000/000.urdf",
        "random_urdfs/001/001.urdf",
    ]  # duck.obj, duck_vhacd.obj, mug.obj, mug_col.obj, 000.obj, 001.obj belong to a URDF
    objects = object_set(tmp_path, fit=True)
    names = [o.name.split("/", 3)[-1] for o in objects]
    assert len(objects) == 5 and names[0].endswith("duck_vhacd") and names[2].endswith("mug")
    duck = objects[0]
    assert not duck.is_convex and len(duck.parts) > 1  # the collision mesh gives the pieces
    for spec in objects:
        assert 0.03 - 1e-9 <= spec.extents.max() <= 0.12 + 1e-9
    assert len(object_set(tmp_path, size=2, fit=True)) == 2


def _good_box(root):
    v, f = hull_mesh(box_points(0.04, 0.05, 0.06))
    meshes.write_obj(root / "good.obj", v, f)


BROKEN = {
    "garbage.obj": b"v 0 0 zero\nf 1 2 3\n",
    "binary.stl": bytes(range(256)) * 4,
    "nan.obj": b"v nan 0 0\nv 0.05 0 0\nv 0 0.05 0\nv 0 0 0.05\nf 1 2 3\nf 1 3 4\nf 1 4 2\n"
    b"f 2 4 3\n",
    "no_mesh.urdf": b'<robot name="r"><link name="l"><visual><geometry>'
    b'<mesh filename="meshes/gone.obj"/></geometry></visual></link></robot>',
    "unclosed.urdf": b'<robot name="r"><link name="l">',
    # a part whose face names a vertex the file lacks, beside a whole one: not dropped
    "missing_vertex.obj": b"v 0 0 0\nv 0.05 0 0\nv 0 0.05 0\nv 0 0 0.05\no whole\nf 1 2 3\n"
    b"f 1 3 4\nf 1 4 2\nf 2 4 3\no broken\nf 1 2 9\n",
    "zero_index.obj": b"v 0 0 0\nv 0.05 0 0\nv 0 0.05 0\nv 0 0 0.05\nf 0 1 2\nf 1 3 4\n"
    b"f 1 4 2\nf 2 4 3\n",
    "flat.stl": b"solid f\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 0.05 0 0\n"
    b"vertex 0 0.05 0\nendloop\nendfacet\nendsolid f\n",
}


@pytest.mark.parametrize("name", sorted(BROKEN))
def test_a_broken_file_in_a_folder_is_named_when_the_set_is_opened(tmp_path, name):
    _good_box(tmp_path)
    (tmp_path / name).write_bytes(BROKEN[name])
    with pytest.raises(ObjectFileError, match=name.replace(".", r"\.")) as info:
        object_set(tmp_path)
    assert info.value.path == tmp_path / name
    if name == "no_mesh.urdf":
        assert "gone.obj" in str(info.value) and "does not exist" in str(info.value)
    if name == "nan.obj":
        assert "NaN" in str(info.value)
    if name == "missing_vertex.obj":
        assert "group 'broken' refers to vertex 9, but the file has 4 vertices" in str(info.value)
    if name == "zero_index.obj":
        assert "vertex index 0" in str(info.value)
    if name == "flat.stl":
        assert "3 vertices and 1 triangles" in str(info.value)


def test_unreadable_file_is_named(tmp_path):
    import os

    _good_box(tmp_path)
    locked = tmp_path / "locked.obj"
    locked.write_text((tmp_path / "good.obj").read_text())
    locked.chmod(0)
    try:
        if os.access(locked, os.R_OK):  # root reads anything: make it a folder instead
            locked.chmod(0o644)
            locked.unlink()
            locked.mkdir()
            (tmp_path / "locked.urdf").write_text(
                '<robot name="r"><link name="l"><visual><geometry><mesh filename="locked.obj"/>'
                "</geometry></visual></link></robot>"
            )
            target = "locked.urdf"
        else:
            target = "locked.obj"
        with pytest.raises(ObjectFileError, match=target.replace(".", r"\.")):
            object_set(tmp_path)
    finally:
        if locked.is_file():
            locked.chmod(0o644)


def test_folder_objects_of_a_wrong_unit_are_refused_unless_fitted(tmp_path):
    v, f = hull_mesh(box_points(40.0, 60.0, 20.0))  # millimetres read as metres
    big = tmp_path / "big"
    big.mkdir()
    meshes.write_obj(big / "big_box.obj", v, f)
    with pytest.raises(
        ObjectFileError, match=r"big_box\.obj.*6000 x 4000 x 2000 cm.*metres.*scale=0\.001"
    ):
        object_set(big)
    small = tmp_path / "small"
    small.mkdir()
    meshes.write_obj(small / "tiny.obj", v * 1e-4, f)  # 6 mm: holdable, but not a trained size
    with pytest.warns(UserWarning, match=r"1 of the 1 objects.*tiny"):
        assert np.max(object_set(small)[0].extents) == pytest.approx(0.006)
    fitted = object_set(big, fit=True)[0]
    np.testing.assert_allclose(np.sort(fitted.extents), [0.04, 0.08, 0.12], atol=1e-9)
    scaled = object_set(big, scale=0.001)[0]
    np.testing.assert_allclose(np.sort(scaled.extents), [0.02, 0.04, 0.06], atol=1e-9)
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "notes.txt").write_text("no meshes here")
    with pytest.raises(ValueError, match="no object file"):
        object_set(empty)


def test_a_users_objects_load_unless_no_grasp_can_hold_them(tmp_path):
    """The flat 12 cm object of random_urdfs 907..993 fits across its 3.4 cm side: it loads, and
    one warning names the objects outside the trained sizes; only sizes no grasp can hold (wider
    than the open hand, or a wrong unit) are refused."""
    import shutil
    import warnings

    from simulators.grasping.hand.robotiq import Robotiq3F
    from simulators.grasping.hand.sizes import TRAINED_OBJECT_SIZES, open_width

    data = meshes.pybullet_data_path()
    folder = tmp_path / "mine"
    for i in (907, 931, 950, 968, 993):
        shutil.copytree(data / "random_urdfs" / f"{i:03d}", folder / f"{i:03d}")
    for name in ("duck_vhacd.urdf", "duck.obj", "duck_vhacd.obj"):
        shutil.copy(data / name, folder / name)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        objects = object_set(folder)
    assert len(objects) == 6
    extents = [np.sort(objects[i].extents)[::-1] for i in range(len(objects))]
    flat = [e for e in extents if e[0] > TRAINED_OBJECT_SIZES.longest[1]]
    assert flat and all(
        e[2] < open_width(Robotiq3F()) for e in extents
    )  # the 12 cm object is loaded
    mine = [w for w in caught if "trained on" in str(w.message)]
    assert len(mine) == 1 and "longest side 3 to 12 cm" in str(mine[0].message)
    assert str(len(flat)) in str(mine[0].message)
    np.testing.assert_allclose(open_width(Robotiq3F()), 0.1687, atol=5e-4)

    def refused(name, sides):
        with pytest.raises(ObjectFileError, match=r"box\.obj") as err:
            object_set(_box_folder(tmp_path / name, sides))
        return str(err.value)

    assert "no grasp can hold it" in refused("wide", (0.20, 0.19, 0.18))
    assert "millimetres read as metres" in refused("mm", (40.0, 60.0, 50.0))
    assert "scale=0.001" in refused("mm2", (40.0, 60.0, 50.0))
    assert "scale=1000" in refused("tiny", (4e-5, 3e-5, 2e-5))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # inside the trained sizes: no warning
        assert len(object_set(_box_folder(tmp_path / "ok", (0.05, 0.04, 0.03)))) == 1


def _box_folder(folder, sides):
    folder.mkdir()
    v, f = hull_mesh(box_points(*sides))
    meshes.write_obj(folder / "box.obj", v, f)
    return folder
