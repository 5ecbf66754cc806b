"""Rerun the code blocks of docs pages and write what they print into the pages.

Usage (from the repository root)::

    .venv/bin/python docs/refresh_outputs.py docs/tutorials/manifold_inference.md [more pages]

Each page's ``python`` blocks run top to bottom in one namespace, with one torch thread and
torch's global seed 0 (as ``tests/test_docs.py`` runs them). A ``text`` block that directly
follows a ``python`` block is replaced by that block's standard output; a block that prints
without such a ``text`` block after it is reported. Check the prose against the new numbers.
"""

from __future__ import annotations

import contextlib
import io
import re
import sys
import time
import warnings
from pathlib import Path

import torch

_PAIR = re.compile(r"(^```python\n(.*?)^```\n)(\n```text\n(.*?)^```\n)?", re.S | re.M)


def run_block(block: str, name: str, namespace: dict) -> str:
    """Run one code block in ``namespace`` as a reader's interpreter would; returns its stdout.

    The block is compiled without this module's ``from __future__`` imports (a dataclass
    defined on a page needs its annotations evaluated) and its warnings are silenced.
    ``tests/test_docs.py`` runs the pages through this function too.
    """
    buffer = io.StringIO()
    with warnings.catch_warnings(), contextlib.redirect_stdout(buffer):
        warnings.simplefilter("ignore")
        exec(compile(block, name, "exec", dont_inherit=True), namespace)
    return buffer.getvalue()


def refresh(path: Path) -> None:
    """Rewrite the ``text`` output blocks of one page in place."""
    text = path.read_text(encoding="utf-8")
    namespace: dict = {"__name__": "__docs__"}
    out, pos = [], 0
    for i, match in enumerate(_PAIR.finditer(text)):
        start = time.perf_counter()
        printed = run_block(match.group(2), f"{path}[block {i}]", namespace)
        print(f"{path}: block {i} {time.perf_counter() - start:.1f} s", file=sys.stderr)
        out += [text[pos : match.start()], match.group(1)]
        if match.group(3):
            out.append("\n```text\n" + printed + "```\n")
        elif printed:
            print(f"{path}: block {i} printed but has no text block after it", file=sys.stderr)
        pos = match.end()
    out.append(text[pos:])
    path.write_text("".join(out), encoding="utf-8")


def main(argv: list[str]) -> None:
    if not argv:
        raise SystemExit(__doc__)
    torch.set_num_threads(1)
    for name in argv:
        torch.manual_seed(0)
        refresh(Path(name))


if __name__ == "__main__":
    main(sys.argv[1:])
