"""Seeded randomness and atomic writes."""

import os

import numpy as np
import pytest
import torch

from sbi_manifold.utils import (
    as_generator,
    as_numpy_rng,
    atomic_write,
    atomic_write_text,
    seeded,
)


def test_seeded_repeats_and_leaves_the_global_stream_alone():
    torch.manual_seed(123)
    expected_next = torch.rand(3)
    torch.manual_seed(123)
    with seeded(7):
        a = torch.rand(5)
    with seeded(7):
        b = torch.rand(5)
    assert torch.equal(a, b)
    assert torch.equal(torch.rand(3), expected_next)  # the caller's stream is untouched
    with seeded(8):
        assert not torch.equal(torch.rand(5), a)
    torch.manual_seed(7)
    assert torch.equal(torch.rand(5), a)  # the stream of seed 7, not of some fixed seed
    with seeded(None):  # no-op
        torch.rand(1)
    with pytest.raises(ValueError, match="seed must be an int"):
        with seeded("7"):
            pass


def test_generators_from_seeds():
    # The stream of the seed given (not merely a repeatable one), for ints of numpy too.
    expected = torch.rand(4, generator=torch.Generator().manual_seed(3))
    for seed in (3, np.int64(3)):
        assert torch.equal(torch.rand(4, generator=as_generator(seed)), expected)
    assert not torch.equal(torch.rand(4, generator=as_generator(4)), expected)
    g = torch.Generator()
    assert as_generator(g) is g and as_generator(None) is None
    draws = np.random.default_rng(5).integers(1000, size=8)
    assert np.array_equal(as_numpy_rng(5).integers(1000, size=8), draws)
    assert not np.array_equal(as_numpy_rng(6).integers(1000, size=8), draws)
    rng = np.random.default_rng(0)
    assert as_numpy_rng(rng) is rng
    for bad in (1.5, True, "3"):
        with pytest.raises(ValueError, match="seed must be an int, a torch.Generator or None"):
            as_generator(bad)
    with pytest.raises(ValueError, match="seed must be an int, a numpy Generator or None"):
        as_numpy_rng("x")


def test_atomic_write_replaces_or_keeps(tmp_path):
    path = tmp_path / "f.txt"
    atomic_write_text(path, "old")
    with pytest.raises(RuntimeError):
        with atomic_write(path, "w") as f:
            f.write("half")
            raise RuntimeError("interrupted")
    assert path.read_text() == "old"
    assert sorted(os.listdir(tmp_path)) == ["f.txt"]  # no temporary file left behind
    with atomic_write(path) as f:
        torch.save({"a": torch.ones(2)}, f)
    assert torch.equal(torch.load(path, weights_only=True)["a"], torch.ones(2))
    mask = os.umask(0)
    os.umask(mask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~mask  # not mkstemp's 0600
    with pytest.raises(FileNotFoundError, match="does not exist"):
        atomic_write_text(tmp_path / "no" / "f.txt", "x")


def test_broadcast_shapes_matches_torch():
    from sbi_manifold.utils import broadcast_shapes

    for shapes in [((3, 1), (4,)), ((), (2, 3)), ((2, 1, 3), (5, 1)), ((0,), (1,)), ((7,),)]:
        assert broadcast_shapes(*shapes) == torch.broadcast_shapes(*shapes)
    with pytest.raises(RuntimeError, match="do not broadcast"):
        broadcast_shapes((2,), (3,))
