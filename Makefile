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

# The main job on the embedded default (UR10 + 2F-85, procedural objects unless YCB is imported):
# the paper's real-robot protocol (20 scenes x 5 objects, 5 attempts) for the available policies.
# BENCH_POLICIES grows as policies land (the learned NCD policy is issue 5); `oracle` is the
# upper bound of a perfect detector (ground-truth meshes), `random` the lower bound.
BENCH_POLICIES ?= antipodal oracle random
BENCH_OUT ?= out/real_robot_table
BENCH_WORKERS ?= 2
bench: $(STAMP)
	$(VENV)/bin/ncd-bench bench real_robot_table $(foreach p,$(BENCH_POLICIES),--policy $(p)) \
		--out $(BENCH_OUT) --workers $(BENCH_WORKERS) --resume

figures: $(STAMP)
	$(PY) bench/bench_world.py

lint: $(STAMP)
	$(VENV)/bin/ruff check ncd_bench tests bench

clean:
	rm -rf out .pytest_cache
