"""Which code labelled a dataset's shards: the commit of the labelling code, stamped per shard.

A dataset grows from day to day, shard by shard, so its shards may come from several commits
of the code, all with the same trial version (the trial version pins the physics; the commit
names the code that ran it, for anyone who needs to rerun a scene exactly as it was labelled).
:func:`code_version` is

- ``"<commit>"``: the first 12 hex digits of ``HEAD`` in a git checkout whose labelling code
  (``simulators/`` but its shipped models, and ``pyproject.toml``) has no uncommitted change;
- ``"<commit>-dirty"``: the same with such changes (the commit alone does not name the code);
- ``"sbi-manifold <version>"``: an installed package, outside a git checkout.

Shards written before stamps were kept read as :data:`UNRECORDED`.
"""

from __future__ import annotations

import functools
import subprocess
from collections import Counter
from importlib import metadata
from pathlib import Path

__all__ = ["UNRECORDED", "code_version", "describe_codes"]

#: The code version of a shard written before code versions were stamped.
UNRECORDED = "unrecorded"
_ROOT = Path(__file__).resolve().parents[3]
#: What labels grasps, relative to the repository (pathspecs of ``git status``).
_LABELLING_CODE = ("simulators", "pyproject.toml", ":(exclude)simulators/grasping/models")


def _git(*args: str) -> str | None:
    """Output of ``git -C <repository> args`` (stripped), or None where git or the checkout
    is missing or the command fails."""
    try:
        done = subprocess.run(
            ["git", "-C", str(_ROOT), *args], capture_output=True, text=True, timeout=30
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


@functools.lru_cache(maxsize=1)
def code_version() -> str:
    """The version of the code running in this process (module docstring); one git call per
    process."""
    if (_ROOT / ".git").exists():
        commit = _git("rev-parse", "--short=12", "HEAD")
        status = _git("status", "--porcelain", "--", *_LABELLING_CODE)
        if commit and status is not None:
            return f"{commit}-dirty" if status else commit
    try:
        return f"sbi-manifold {metadata.version('sbi-manifold')}"
    except metadata.PackageNotFoundError:
        return UNRECORDED


def describe_codes(scenes_by_code: dict[str, int] | Counter) -> str:
    """E.g. ``"1a2b3c4d5e6f (500 scenes), unrecorded (133 scenes)"``, most scenes first."""
    items = sorted(scenes_by_code.items(), key=lambda kv: (-kv[1], kv[0]))
    return ", ".join(f"{code} ({n} scenes)" for code, n in items) or "none"
