"""The code version stamped in label shards: a commit, '-dirty' with uncommitted changes to the
labelling code only, the package's version outside a checkout."""

import shutil
import subprocess
from importlib import metadata

import pytest

from simulators.grasping.data import provenance


def _git(root, *args):
    subprocess.run(["git", "-C", str(root), *args], check=True, capture_output=True)


@pytest.fixture
def checkout(tmp_path, monkeypatch):
    """A git repository with the layout of this one, as the root of ``provenance``."""
    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    root = tmp_path / "repo"
    (root / "simulators" / "grasping" / "models").mkdir(parents=True)
    (root / "datasets").mkdir()
    (root / "simulators" / "trial.py").write_text("STEP = 1 / 480\n")
    (root / "simulators" / "grasping" / "models" / "MODEL.md").write_text("card\n")
    (root / "datasets" / "DATASET.md").write_text("card\n")
    (root / "pyproject.toml").write_text("[project]\n")
    _git(root, "init", "-q")
    _git(root, "add", ".")
    _git(root, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "first")
    monkeypatch.setattr(provenance, "_ROOT", root)
    provenance.code_version.cache_clear()
    yield root
    provenance.code_version.cache_clear()


def _head(root) -> str:
    done = subprocess.run(["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"],
                          check=True, capture_output=True, text=True)  # fmt: skip
    return done.stdout.strip()


def test_a_clean_checkout_gives_its_commit(checkout):
    assert provenance.code_version() == _head(checkout)


def test_changes_outside_the_labelling_code_leave_it_clean(checkout):
    (checkout / "simulators" / "grasping" / "models" / "MODEL.md").write_text("new card\n")
    (checkout / "datasets" / "shard-00000.npz").write_bytes(b"new shard")
    assert provenance.code_version() == _head(checkout)


@pytest.mark.parametrize("path", ["simulators/trial.py", "pyproject.toml", "simulators/new.py"])
def test_a_change_of_the_labelling_code_is_dirty(checkout, path):
    (checkout / path).write_text("STEP = 1 / 960\n")
    assert provenance.code_version() == f"{_head(checkout)}-dirty"


def test_outside_a_checkout_the_package_version(tmp_path, monkeypatch):
    monkeypatch.setattr(provenance, "_ROOT", tmp_path)
    provenance.code_version.cache_clear()
    try:
        expected = f"sbi-manifold {metadata.version('sbi-manifold')}"
        assert provenance.code_version() == expected
    finally:
        provenance.code_version.cache_clear()


def test_codes_are_described_most_scenes_first():
    text = provenance.describe_codes({"unrecorded": 133, "1a2b3c4d5e6f": 500})
    assert text == "1a2b3c4d5e6f (500 scenes), unrecorded (133 scenes)"
    assert provenance.describe_codes({}) == "none"
