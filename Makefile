# The two commands of the README: `make demo` and `make test`. Both set up .venv first.
VENV   ?= .venv
PYTHON ?= python3
PY      = $(VENV)/bin/python
STAMP   = $(VENV)/.installed

.PHONY: setup demo demo-manifold test lint docs clean

setup: $(STAMP)

# torch is pinned and installed first: the CPU build of 2.13.0 is what the ranges in
# pyproject.toml then accept, so nothing else pulls a CUDA build.
$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e ".[grasping,dev,docs]"
	touch $(STAMP)

demo: $(STAMP)
	$(PY) examples/grasping.py

demo-manifold: $(STAMP)
	$(PY) examples/manifold_inference.py

lint: $(STAMP)
	$(VENV)/bin/ruff check .

test: $(STAMP) lint
	$(PY) -m pytest -q --durations=15

docs: $(STAMP)
	$(VENV)/bin/mkdocs build --strict

clean:
	rm -rf $(VENV) build *.egg-info
