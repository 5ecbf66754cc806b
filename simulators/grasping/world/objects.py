"""Object sets for the grasping scenes: procedural training sets, third-party evaluation sets, and
a user's folder. One object (:class:`ObjectSpec`, its collision pieces and PyBullet body) is
described in :mod:`simulators.grasping.world.bodies`; its names are re-exported here.

Object sets (:func:`object_set`):

- ``"train"``, ``"val"``, ``"test"``: procedural objects of the project's own (boxes, cylinders,
  spheres, capsules, random convex hulls, and concave composites: L- and T-shapes and hollow mugs
  with a handle), sized for the Robotiq 3F hand (longest side 3 to 12 cm, shortest side at most
  9 cm). Object ``i`` of split ``s`` is generated from the seed sequence ``(SALT, s, i)``, so the
  splits never share an object. These are the only sets to train on.
- ``"pybullet:random_urdfs"`` and ``"pybullet:objects"``: third-party objects shipped with
  ``pybullet_data`` (random blobs, duck, teddy, mug, lego, jenga, ...), for *evaluation on unseen
  objects only*; never train on them.
- a folder path: the user's objects (:func:`folder_files`), laid out like ``pybullet_data``: every
  URDF file in the folder or below it is one object, and so is every OBJ / STL file that no URDF
  references (a mesh a URDF references belongs to that URDF's object, never an object of its own).
  Lengths are multiplied by ``scale``. The folder is checked when the set is opened: every object
  is read and built at once, and a broken or unreadable file, a mesh with NaN vertices or a URDF
  whose mesh is missing raises :class:`ObjectFileError` naming the file.

**Sizes of a user's objects** (an explicit choice): an object of a folder is loaded at its size
after ``scale`` unless no grasp can hold it, which raises an :class:`ObjectFileError` naming the
file, its size and why:

- its shortest side exceeds the open hand's width
  (:func:`~simulators.grasping.hand.sizes.open_width`, 16.8 cm for the Robotiq 3F, 8 cm for
  the parallel jaw): it fits in the open hand in no orientation;
- its longest side is over 1 m or under 5 mm: the size of a wrong unit (a mesh in millimetres
  read as metres is 1000 times too large), refused with the scale that reads it right.

An object the hand can hold but outside the hand's sizes (``Hand.object_sizes``; for the
Robotiq 3F those the procedural sets are fitted to, and so a model trained on them has seen,
:data:`~simulators.grasping.hand.sizes.TRAINED_OBJECT_SIZES`: longest side 3 to 12 cm,
shortest at most 9 cm) is loaded as it is, with one warning per set that names those objects
and that range. ``fit=True`` instead scales every object into the
range, the way the third-party sets, whose units are known to be arbitrary, always are.

Every object rests on a statically stable face (``bodies.make_spec``).
Third-party objects are scaled uniformly to fit the hand when they do not (see :func:`fit_to_hand`).
"""

from __future__ import annotations

import functools
import os
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from simulators.grasping.hand.base import Hand, ObjectSizes
from simulators.grasping.hand.hands import as_hand
from simulators.grasping.hand.sizes import open_width
from simulators.grasping.world import meshes
from simulators.grasping.world.bodies import (
    ObjectSpec,
    cache_dir,
    collision_parts,
    fit_to_hand,
    load_object,
    make_spec,
    object_pose_in_world,
    world_mesh,
)
from simulators.grasping.world.meshes import is_closed_mesh, mesh_center_of_mass, mesh_volume
from simulators.grasping.world.procedural import FAMILIES, make_procedural

__all__ = [
    "ObjectSpec",
    "ObjectSet",
    "ObjectFileError",
    "object_set",
    "object_set_names",
    "folder_files",
    "make_spec",
    "collision_parts",
    "load_object",
    "world_mesh",
    "object_pose_in_world",
    "mesh_volume",
    "mesh_center_of_mass",
    "is_closed_mesh",
    "fit_to_hand",
    "cache_dir",
]

SPLIT_SIZES = {"train": 1000, "val": 100, "test": 100}
SPLIT_CODES = {"train": 0, "val": 1, "test": 2}
SALT = 20230309  # fixed entropy shared by all procedural splits
PYBULLET_OBJECTS = (
    "duck_vhacd.urdf",
    "teddy_vhacd.urdf",
    "objects/mug.urdf",
    "lego/lego.urdf",
    "jenga/jenga.urdf",
    "cube_small.urdf",
    "sphere_small.urdf",
    "block.urdf",
)
MESH_SUFFIXES = (".obj", ".stl", ".urdf")


# ----------------------------------------------------------------------------------------------
# Object sets


class ObjectSet(Sequence[ObjectSpec]):
    """A lazily built, indexable set of objects.

    Args:
        name: the set's name.
        size: number of objects.
        build: ``build(i) -> ObjectSpec``, called once per index (results are kept).
    """

    def __init__(self, name: str, size: int, build: Callable[[int], ObjectSpec]) -> None:
        self.name = name
        self._size = int(size)
        self._build = build
        self._cache: dict[int, ObjectSpec] = {}

    def __len__(self) -> int:
        return self._size

    def __getitem__(self, index: int) -> ObjectSpec:  # type: ignore[override]
        if not isinstance(index, int | np.integer):
            raise TypeError(f"object sets are indexed by int, got {type(index).__name__}")
        i = int(index)
        if i < 0:
            i += self._size
        if not 0 <= i < self._size:
            raise IndexError(
                f"index {index} out of range for object set {self.name!r} of size {self._size}"
            )
        if i not in self._cache:
            self._cache[i] = self._build(i)
        return self._cache[i]

    def sample_index(self, rng: np.random.Generator) -> int:
        """An index drawn uniformly."""
        return int(rng.integers(self._size))

    def sample(self, rng: np.random.Generator) -> ObjectSpec:
        """An object drawn uniformly (the paper's "we sample uniformly an object mesh")."""
        return self[self.sample_index(rng)]

    def __repr__(self) -> str:
        return f"ObjectSet({self.name!r}, size={self._size})"


def object_set_names() -> list[str]:
    """The built-in set names (a folder path is accepted too)."""
    return [*SPLIT_SIZES, "pybullet:random_urdfs", "pybullet:objects"]


def object_set(
    name: str | os.PathLike | ObjectSet,
    size: int | None = None,
    scale: float = 1.0,
    fit: bool = False,
    hand: Hand | str | None = None,
) -> ObjectSet:
    """An object set by name.

    Args:
        name: ``"train"``, ``"val"``, ``"test"`` (procedural; the only ones for training),
            ``"pybullet:random_urdfs"``, ``"pybullet:objects"`` (third-party, evaluation only), a
            folder of OBJ / STL / URDF files, or an :class:`ObjectSet` (returned as it is).
        size: number of objects of a procedural split (defaults 1000 / 100 / 100), or the first
            ``size`` objects of another set.
        scale: factor applied to the meshes of a folder (e.g. 0.001 for millimetres); the
            third-party sets are fitted to the hand (:func:`fit_to_hand`).
        fit: fit a folder's objects to the hand like the third-party sets, instead of refusing
            those of the wrong size (module docstring).
        hand: the hand whose sizes (``Hand.object_sizes``) and open width the third-party
            and folder sets are fitted to and checked against (default the Robotiq 3F); the
            procedural sets are the same for every hand.

    Raises:
        ObjectFileError: a folder's object that cannot be read, or of the wrong size.
        ValueError: an unknown name, or a ``scale`` other than 1 for a built-in set.
    """
    if isinstance(name, ObjectSet):
        return name
    if size is not None and size <= 0:
        raise ValueError(f"size must be positive, got {size}")
    key = str(name)
    hand = as_hand(hand)
    if key in object_set_names() and scale != 1.0:  # it would be ignored without a word
        raise ValueError(
            f"scale is a factor of a folder's meshes; the set {key!r} has its own sizes, got "
            f"scale={scale}"
        )
    if key in SPLIT_SIZES:
        code = SPLIT_CODES[key]
        return ObjectSet(
            key, size or SPLIT_SIZES[key], functools.partial(_procedural_object, key, code)
        )
    if key == "pybullet:random_urdfs":
        root = meshes.pybullet_data_path() / "random_urdfs"
        # a few shipped meshes are broken (000..999: number 168 has only NaN vertices)
        files = [
            root / f"{i:03d}" / f"{i:03d}.urdf"
            for i in range(1000)
            if b"nan" not in (root / f"{i:03d}" / f"{i:03d}.obj").read_bytes().lower()
        ]
        return _pybullet_set(key, files, size, hand.object_sizes)
    if key == "pybullet:objects":
        files = [meshes.pybullet_data_path() / f for f in PYBULLET_OBJECTS]
        return _pybullet_set(key, [f for f in files if f.exists()], size, hand.object_sizes)
    path = Path(key).expanduser()
    if path.is_dir():
        return _folder_set(path, size, float(scale), fit, hand)
    if os.sep in key or path.suffix:
        raise FileNotFoundError(f"object set folder {path} does not exist")
    raise ValueError(f"unknown object set {key!r}; valid: {object_set_names()} or a folder path")


def _procedural_object(split: str, code: int, index: int) -> ObjectSpec:
    rng = np.random.default_rng(np.random.SeedSequence([SALT, code, index]))
    family = str(rng.choice(list(FAMILIES), p=list(FAMILIES.values())))
    vertices, faces, parts, convex = make_procedural(family, rng)
    return make_spec(
        f"{split}/{index:04d}-{family}",
        vertices,
        faces,
        f"procedural:{family}",
        parts,
        is_convex=convex,
        fit=True,
    )


def _pybullet_set(name: str, files: list[Path], size: int | None, sizes: ObjectSizes) -> ObjectSet:
    """A third-party set, built lazily and fitted to the hand's ``sizes``."""
    files = files[: size or len(files)]

    def build(i: int) -> ObjectSpec:
        vertices, faces, parts = meshes.read_object_file(files[i])
        label = f"{name}/{files[i].stem}"
        return make_spec(label, vertices, faces, str(files[i]), parts, fit=True, sizes=sizes)

    return ObjectSet(name, len(files), build)


class ObjectFileError(ValueError):
    """An object file of a folder that cannot be used; ``path`` is the file."""

    def __init__(self, path: Path, problem: str) -> None:
        super().__init__(f"object file {path}: {problem}")
        self.path = path


def folder_files(folder: str | os.PathLike) -> list[Path]:
    """The object files of a folder laid out like ``pybullet_data``, sorted by relative path.

    Every ``.urdf`` file in the folder or below it, and every ``.obj`` / ``.stl`` file that no
    URDF references (the meshes of a URDF are parts of its object). Hidden folders are skipped.

    Raises:
        ObjectFileError: a URDF that cannot be parsed. ValueError: no object file at all.
    """
    root = Path(folder)
    found = [
        f
        for f in root.rglob("*")
        if f.is_file()
        and f.suffix.lower() in MESH_SUFFIXES
        and not any(part.startswith(".") for part in f.relative_to(root).parts)
    ]
    referenced: set[Path] = set()
    for urdf in (f for f in found if f.suffix.lower() == ".urdf"):
        try:
            referenced.update(meshes.urdf_mesh_files(urdf))
        except (OSError, ValueError) as err:
            raise ObjectFileError(urdf, str(err)) from err
    files = sorted(
        (f for f in found if f.suffix.lower() == ".urdf" or f.resolve() not in referenced),
        key=lambda f: f.relative_to(root).as_posix(),
    )
    if not files:
        raise ValueError(
            f"folder {root} holds no object file: no URDF, and no OBJ / STL file of its own"
        )
    return files


def _folder_set(folder: Path, size: int | None, scale: float, fit: bool, hand: Hand) -> ObjectSet:
    """A user's folder as a set, every object built (and so checked) now."""
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be positive and finite, got {scale}")
    name = f"folder:{folder}"
    files = folder_files(folder)[: size or None]
    specs = [_folder_object(name, folder, f, scale, fit, hand) for f in files]
    sizes = hand.object_sizes
    outside = [s.name.rsplit("/", 1)[-1] for s in specs if not sizes.contains(s.extents)]
    if outside:
        warnings.warn(
            f"{len(outside)} of the {len(specs)} objects of {folder} lie outside the sizes the "
            f"hand {hand.name} holds and its model was trained on ({sizes.describe()}): "
            f"{', '.join(outside[:8])}{' ...' if len(outside) > 8 else ''}; they are loaded at "
            "their size (fit=True scales them into that range)",
            stacklevel=3,
        )
    return ObjectSet(name, len(specs), specs.__getitem__)


def _folder_object(
    name: str, folder: Path, path: Path, scale: float, fit: bool, hand: Hand
) -> ObjectSpec:
    label = path.relative_to(folder).with_suffix("").as_posix()
    try:
        vertices, faces, parts = meshes.read_object_file(path, scale)
        sizes = hand.object_sizes
        spec = make_spec(f"{name}/{label}", vertices, faces, str(path), parts, fit=fit, sizes=sizes)
    except (OSError, ValueError, IndexError, UnicodeDecodeError) as err:
        raise ObjectFileError(path, f"{type(err).__name__}: {err}") from err
    problem = _unholdable(spec.extents, scale, open_width(hand))
    if problem:
        size_cm = " x ".join(f"{x:.4g}" for x in np.sort(spec.extents)[::-1] * 100)
        raise ObjectFileError(path, f"its size {size_cm} cm (after scale {scale:g}) {problem}")
    return spec


#: Longest sides (m) that only a wrong unit gives: no grasp holds them, whatever the hand.
UNIT_SIZES = (0.005, 1.0)


def _unholdable(extents: np.ndarray, scale: float, width: float) -> str | None:
    """Why no grasp can hold an object of sides ``extents`` (m), or None (module docstring)."""
    longest, shortest = float(np.max(extents)), float(np.min(extents))
    if longest > UNIT_SIZES[1]:
        return (
            "says millimetres read as metres (a longest side over 1 m); open the folder "
            f"with scale={scale * 0.001:g}"
        )
    if longest < UNIT_SIZES[0]:
        return (
            "is under 5 mm: too small for any grasp, or metres read as millimetres; "
            f"open the folder with scale={scale * 1000:g}"
        )
    if shortest > width:
        return (
            f"is wider than the open hand in every direction (shortest side {100 * shortest:.3g} "
            f"cm, the open hand spans {100 * width:.3g} cm): no grasp can hold it"
        )
    return None
