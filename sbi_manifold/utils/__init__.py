"""Small helpers shared by the library and the simulators: seeded randomness, atomic writes,
devices of distributions."""

from sbi_manifold.utils.io import atomic_write, atomic_write_bytes, atomic_write_text
from sbi_manifold.utils.random import as_generator, as_numpy_rng, seeded
from sbi_manifold.utils.shapes import broadcast_shapes

__all__ = [
    "seeded",
    "as_generator",
    "as_numpy_rng",
    "atomic_write",
    "atomic_write_text",
    "atomic_write_bytes",
    "broadcast_shapes",
]
