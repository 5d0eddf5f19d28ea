# ncd-bench: every target sets itself up first (a venv in .venv with the pinned packages).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export MUJOCO_GL ?= egl

.PHONY: setup test test-fast bench figures lint clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q

test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not slow"

# The main job on the embedded default (UR10 + 2F-85, procedural objects unless YCB is imported).
# Until the executor lands (issue 4) this generates and captures the real-robot protocol's scenes
# and prints the world's figures.
bench: $(STAMP)
	$(VENV)/bin/ncd-bench scenes real_robot_table --out out/real_robot_table
	$(VENV)/bin/ncd-bench bench-world --task real_robot_table --out out/bench-world

figures: $(STAMP)
	$(PY) bench/bench_world.py

lint: $(STAMP)
	$(VENV)/bin/ruff check ncd_bench tests bench

clean:
	rm -rf out .pytest_cache
