# Two set-up commands on a fresh machine with Python 3.11+:
#   make demo   creates .venv if missing, installs the package, runs the main job on TetraWinding-v0 (the
#               paper's task) and then on TetraWinding-v1 (the winding-complete task), printing each result;
#               the planned references of both default tasks ship with the package (nothing is planned);
#               another configuration plans once (minutes: the demo says so, and how long it has been), cached.
#               make demo-v0 / make demo-v1 run one of the two.
#   make test   creates/updates .venv, installs with the dev extra, runs the fast test suite (the slow tier:
#               .venv/bin/python -m pytest -m slow)
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
# pyproject.toml asks for torch>=2.2 (any build); here the CPU build 2.13.0, which these machines
# hold on disk, is installed first, so that the range resolves to it and pip downloads no CUDA build.
TORCH  := torch==2.13.0

.PHONY: demo demo-v0 demo-v1 test lint clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(VENV)/.runtime-installed: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e .
	touch $@

$(VENV)/.dev-installed: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet $(TORCH)
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	touch $(VENV)/.runtime-installed $@

demo: $(VENV)/.runtime-installed
	$(BIN)/python scripts/demo.py
	$(BIN)/python scripts/demo.py --env TetraWinding-v1 --out runs/demo_v1

demo-v0: $(VENV)/.runtime-installed
	$(BIN)/python scripts/demo.py

demo-v1: $(VENV)/.runtime-installed
	$(BIN)/python scripts/demo.py --env TetraWinding-v1 --out runs/demo_v1

# The suite runs on WORKERS processes (pytest-xdist; they share one fresh cache of plans and compiled code).
WORKERS ?= 2

test: $(VENV)/.dev-installed
	$(BIN)/python -m pytest -q -n $(WORKERS) --dist worksteal

lint: $(VENV)/.dev-installed
	$(BIN)/ruff check .
	$(BIN)/mypy winding_env agents

clean:
	rm -rf $(VENV) runs .pytest_cache .mypy_cache .ruff_cache
