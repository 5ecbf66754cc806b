"""The documentation cannot rot: tutorial code runs, and every picture it links to exists.

- The ``python`` code blocks of the tutorials listed in ``RUN_ALL`` are run top to bottom in one
  namespace, as a reader would paste them; a block that raises fails the test and names the
  block.
- The ``python`` blocks of the home page and of the grasping tutorials run too (a few scenes,
  200 grasp trials and one planned grasp, about 20 s); no tutorial shows code it does not run.
- ``mkdocs build --strict`` passes: every page, link and API docstring renders (about 7 s).
- Every image link ``![...](path)`` of every Markdown page under ``docs/`` points at a file that
  exists, and every figure ``docs/make_figures.py`` writes is linked from some page.
"""

from __future__ import annotations

import importlib.util
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

DOCS = Path(__file__).resolve().parents[1] / "docs"
RUN_ALL = ["tutorials/manifold_inference.md", "tutorials/own_problem.md"]
OTHERS = [
    "index.md",
    "tutorials/grasp_prior.md",
    "tutorials/grasp_simulator.md",
    "tutorials/grasp_planning.md",
    "tutorials/own_hand.md",
]

_BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)
_IMAGE = re.compile(r"!\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def _load_refresh_tool():
    """``docs/refresh_outputs.py``, whose ``run_block`` runs a page's blocks for both."""
    spec = importlib.util.spec_from_file_location("refresh_outputs", DOCS / "refresh_outputs.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


_REFRESH = _load_refresh_tool()


def python_blocks(page: str) -> list[str]:
    """The ``python`` fenced blocks of a docs page, in order."""
    return _BLOCK.findall((DOCS / page).read_text(encoding="utf-8"))


def run_blocks(page: str, blocks: list[str] | None = None) -> dict:
    """Run a page's python blocks (or the given ones) in one namespace; returns the namespace.
    Each block runs through ``docs/refresh_outputs.py``'s ``run_block``, as a reader's
    interpreter runs it."""
    namespace: dict = {"__name__": "__docs__"}
    threads = torch.get_num_threads()
    try:
        for i, block in enumerate(python_blocks(page) if blocks is None else blocks):
            try:
                _REFRESH.run_block(block, f"{page}[block {i}]", namespace)
            except Exception as error:  # noqa: BLE001 - re-raised with the block named
                raise AssertionError(
                    f"{page}: code block {i} raised {type(error).__name__}: {error}\n"
                    f"--- block {i} ---\n{block}"
                ) from error
    finally:
        torch.set_num_threads(threads)
    return namespace


@pytest.mark.slow
@pytest.mark.parametrize("page", RUN_ALL)
def test_tutorial_code_runs(page):
    """Every python block of the statistician's tutorials runs (about 30 s each on 2 cores)."""
    ns = run_blocks(page)
    if page == "tutorials/own_problem.md":
        _check_own_problem(ns)
        return
    assert len(python_blocks(page)) >= 10
    # a few facts the text states about what the code printed
    assert ns["theta_map"].norm().sub(1).abs() < 1e-5
    assert float(ns["error"]) < 20.0  # MAP within 20 degrees of the exact posterior mode
    assert ns["coverage"].coverage.shape == (3,)
    assert type(ns["ensemble"]).__name__ == "EnsembleRatioEstimator"
    assert ns["theta_sbi"].norm().sub(1).abs() < 1e-5


def _check_own_problem(ns: dict) -> None:
    """Facts the camera-pose tutorial states about what its code printed."""
    manifold = ns["manifold"]
    manifold.check(ns["theta_map"][None], atol=1e-6)
    manifold.check(ns["samples"], atol=1e-5)
    assert type(ns["ensemble"]).__name__ == "EnsembleRatioEstimator"
    position_gap, angle_gap = manifold.dist_factors(ns["theta_map"], ns["exact"].point)
    assert float(position_gap) < 0.3 and float(angle_gap) < 0.35  # within the posterior's width
    assert ns["maps"].shape == (20, 7)
    # sbi's Adam steps all leave the sphere, where the prior has no density: its MAP is one of
    # its initial prior draws, on the manifold but never refined towards the exact MAP
    manifold.check(ns["theta_sbi"], atol=1e-5)
    sbi_gap = manifold.dist_factors(ns["theta_sbi"][0], ns["exact"].point)[0]
    assert float(sbi_gap) > 2 * float(position_gap)
    assert ns["coverage"].coverage.shape == (3,) and ns["sbi_coverage"].coverage.shape == (3,)


@pytest.mark.slow
@pytest.mark.parametrize("page", OTHERS)
def test_other_pages_code_runs(page):
    assert python_blocks(page), f"{page} has no python block"
    run_blocks(page)


def _pages() -> list[Path]:
    return sorted(DOCS.rglob("*.md"))


def test_image_links_exist():
    missing = []
    for page in _pages():
        for target in _IMAGE.findall(page.read_text(encoding="utf-8")):
            if re.match(r"^[a-z]+://", target):
                missing.append(f"{page.relative_to(DOCS)}: external image {target}")
                continue
            if not (page.parent / target).resolve().is_file():
                missing.append(f"{page.relative_to(DOCS)}: {target}")
    assert not missing, "image links to missing files:\n" + "\n".join(missing)


def test_figures_of_make_figures_are_linked():
    script = (DOCS / "make_figures.py").read_text(encoding="utf-8")
    figures = set(re.findall(r"img/([\w\-]+\.png)", script))
    assert figures, "docs/make_figures.py names no img/*.png"
    linked = {Path(t).name for p in _pages() for t in _IMAGE.findall(p.read_text("utf-8"))}
    assert figures <= linked, f"figures written but never shown: {sorted(figures - linked)}"


@pytest.mark.slow
def test_site_builds_strict(tmp_path):
    mkdocs = Path(sys.executable).with_name("mkdocs")
    if not mkdocs.exists() and shutil.which("mkdocs") is None:
        pytest.skip("mkdocs is not installed (the docs extra)")
    command = [
        str(mkdocs) if mkdocs.exists() else "mkdocs",
        "build",
        "--strict",
        "--site-dir",
        str(tmp_path / "site"),
    ]
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    result = subprocess.run(
        command, cwd=DOCS.parent, capture_output=True, text=True, env=env, timeout=120
    )
    assert result.returncode == 0, f"mkdocs build --strict failed:\n{result.stderr[-3000:]}"


@pytest.mark.slow
def test_readme_quick_start_runs():
    """The README's quick start runs as written and its comments hold: the MAP is near x_o (the
    exact posterior is PS(x_o, 20), whose mode is x_o) and every sample lies on S^2."""
    readme = (DOCS.parent / "README.md").read_text(encoding="utf-8")
    namespace = run_blocks("README.md", _BLOCK.findall(readme))
    x_o, samples = namespace["x_o"], namespace["samples"]
    theta_map = namespace["posterior"].map(x_o)
    angle = torch.rad2deg(torch.arccos(torch.clamp(theta_map @ x_o, -1.0, 1.0)))
    assert float(angle) < 15.0
    assert float((samples.norm(dim=-1) - 1).abs().max()) < 1e-5


def test_no_page_shows_python_it_does_not_run():
    """Python is fenced ``python`` (run by the tests above), never ``py`` or ``python3``, and
    every page with python blocks is run by a test."""
    pages_run = set(RUN_ALL) | set(OTHERS)
    for path in _pages():
        page = path.relative_to(DOCS).as_posix()
        text = path.read_text(encoding="utf-8")
        assert not re.search(r"^```(py|python3|pycon)\s*$", text, re.M), page
        if python_blocks(page):
            assert page in pages_run, f"{page} has python blocks that no test runs"
