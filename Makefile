# ncd-bench: every target sets itself up first (a venv in .venv with the pinned packages).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export MUJOCO_GL ?= egl

.PHONY: ycb setup test test-fast bench bench-test results figures lint clean train train-families-ycb train-families-ycb-finetune eval-ncd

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

# The main job on the embedded default (UR10 + 2F-85, the procedural objects that fit it):
# the paper's real-robot protocol (20 scenes x 5 objects, 5 attempts) for the available policies.
# `ncd` is the paper's method, `grasp-only` its baseline; `ncd-body`'s NCD learned the palm
# housing too, which the paper's collision region leaves out, and the `-housing` variants check
# it on the observed cloud instead; `ncd-evidence`'s NCD also counts the observed points in and
# around each grasp's GSR (an extension); `label-oracle` ranks ground-truth labels (a perfect
# detector of label-good grasps, no upper bound), `sim-oracle` tries those in a copy of the
# simulation first (docs/policies.md); `random` is the lower bound.
# Every available policy by default (`ncd-bench policies`: the registry, entry points included).
BENCH_POLICIES ?= $(shell $(VENV)/bin/ncd-bench policies)
BENCH_OUT ?= out/real_robot_table
BENCH_WORKERS ?= 2
bench: $(STAMP)
	$(VENV)/bin/ncd-bench bench real_robot_table $(foreach p,$(BENCH_POLICIES),--policy $(p)) \
		--out $(BENCH_OUT) --workers $(BENCH_WORKERS) --resume

# The README's headline: the shipped weights on the held-out test seeds of the three tables
# (procedural, held-out families, YCB: imported from YCB_DIR, or downloaded when it is absent).
# The test split is for final figures: run it once per weights, never to choose a setting.
TEST_TABLES ?= real_robot_table real_robot_table_families real_robot_table_ycb
TEST_POLICIES ?= ncd grasp-only antipodal
TEST_OUT ?= out/test_split
bench-test: ycb
	for t in $(TEST_TABLES); do $(VENV)/bin/ncd-bench bench $$t --split test \
		$(foreach p,$(TEST_POLICIES),--policy $(p)) --out $(TEST_OUT)/$$t --workers $(BENCH_WORKERS) --resume || exit 1; done

# The generated part of docs/results.md (between its markers; the rest of the page is kept) and a
# self-contained report.html in each folder, from finished benchmark folders (their report.json
# and run.json): `make results RESULTS_DIRS="out/real_robot_table out/rrt_100"`.
RESULTS_DIRS ?= $(BENCH_OUT)
RESULTS_MD ?= docs/results.md
results: $(STAMP)
	$(VENV)/bin/ncd-bench report $(RESULTS_DIRS) --md $(RESULTS_MD) --html

# Candidate weights on the families corpus and the YCB seen split (issue 19; not shipped yet:
# docs/generalization.md has how they compare), from scratch, resumable (rerun after an
# interruption): YCB from a local folder in the official layout (YCB_DIR), or downloaded when it
# is absent; training scenes of the families corpus (training seeds) and of the YCB seen split
# (tasks/train_ycb.yaml), never a procedural table object or a novel object; one training stage
# (tasks/train/families_ycb/stage1.yaml) -> runs/families_ycb/stage1/model.pt.
YCB_DIR ?= ../shared/assets/ycb
# The YCB objects: imported from the local folder YCB_DIR (the official google_16k layout), or
# downloaded from the official archives when it is absent (cached: a second run is quick).
ycb: $(STAMP)
	@if [ -d "$(YCB_DIR)" ]; then echo "YCB: importing the local copy $(YCB_DIR)"; \
		$(VENV)/bin/ncd-bench assets import-ycb $(YCB_DIR); \
	else echo "YCB: $(YCB_DIR) not found, downloading the official archives"; \
		$(VENV)/bin/ncd-bench assets fetch-ycb; fi
FAMILIES_SCENES ?= 280
YCB_SCENES ?= 40
FY_DATA ?= data/families_ycb
train-families-ycb: ycb
	$(VENV)/bin/ncd-bench datagen train_families --scenes $(FAMILIES_SCENES) --out $(FY_DATA)/families --workers 2
	$(VENV)/bin/ncd-bench datagen train_ycb --scenes $(YCB_SCENES) --out $(FY_DATA)/ycb --workers 2
	$(VENV)/bin/ncd-bench train tasks/train/families_ycb/stage1.yaml --resume

# Second candidate recipe (issue 19, docs/generalization.md): the shipped weights trained further
# on the same corpus (FY_FAMILIES_SCENES families scenes, FY_YCB_SCENES of the YCB seen split)
# with the third stage's losses, NCD's pairs half from the shipped detector's own mined candidates
# (tasks/train/families_ycb/finetune.yaml) -> runs/families_ycb/finetune/model.pt. Resumable.
FY_FAMILIES_SCENES ?= 160
FY_YCB_SCENES ?= 60
train-families-ycb-finetune: ycb
	$(VENV)/bin/ncd-bench datagen train_families --scenes $(FY_FAMILIES_SCENES) --out $(FY_DATA)/families --workers 2
	$(VENV)/bin/ncd-bench datagen train_ycb --scenes $(FY_YCB_SCENES) --out $(FY_DATA)/ycb --workers 2
	$(VENV)/bin/ncd-bench mine --data $(FY_DATA)/families --out $(FY_DATA)/families-mined --workers 2
	$(VENV)/bin/ncd-bench mine --data $(FY_DATA)/ycb --out $(FY_DATA)/ycb-mined --workers 2
	$(VENV)/bin/ncd-bench train tasks/train/families_ycb/finetune.yaml --resume

# Regenerates the shipped weights (ncd_procedural*.pt) from scratch: training data of tasks/train_scenes.yaml (the
# real-robot table's piles over the whole object set, its non-novel objects only), then two
# training stages, the second starting from the first. The detector's own candidates are mined
# with the second stage's weights (labelled for the GSR and the palm housing), and two third
# stages start from stage 2 and learn from them: the paper-GSR `ncd` weights and the `ncd-body`
# weights, whose NCD also learned the housing. Last, the `ncd-evidence` weights: stage 3 with its
# NCD decoder alone trained again, reading observed-cloud evidence (resumable: rerun after a crash).
TRAIN_SCENES ?= 160
TRAIN_DATA ?= data/train_scenes
WEIGHTS ?= ncd_bench/models/weights/ncd_procedural.pt
BODY_WEIGHTS ?= ncd_bench/models/weights/ncd_procedural_body.pt
EVIDENCE_WEIGHTS ?= ncd_bench/models/weights/ncd_procedural_evidence.pt
train: $(STAMP)
	$(VENV)/bin/ncd-bench datagen train_scenes --scenes $(TRAIN_SCENES) --out $(TRAIN_DATA) --workers 2
	$(VENV)/bin/ncd-bench train tasks/train/ncd.yaml --data $(abspath $(TRAIN_DATA)) --resume
	$(VENV)/bin/ncd-bench train tasks/train/ncd_stage2.yaml --data $(abspath $(TRAIN_DATA)) --resume
	$(VENV)/bin/ncd-bench mine --weights runs/ncd_stage2/model.pt --data $(TRAIN_DATA) --out $(TRAIN_DATA)-mined --workers 2 --housing
	$(VENV)/bin/ncd-bench train tasks/train/ncd_stage3.yaml --data $(abspath $(TRAIN_DATA)) \
		--candidates $(abspath $(TRAIN_DATA))-mined --resume --install $(WEIGHTS)
	$(VENV)/bin/ncd-bench train tasks/train/ncd_body.yaml --data $(abspath $(TRAIN_DATA)) \
		--candidates $(abspath $(TRAIN_DATA))-mined --resume --install $(BODY_WEIGHTS)
	$(VENV)/bin/ncd-bench train tasks/train/ncd_evidence.yaml --data $(abspath $(TRAIN_DATA)) \
		--candidates $(abspath $(TRAIN_DATA))-mined --resume --install $(EVIDENCE_WEIGHTS)

# NCD against the exact check on held-out scenes of seen and of novel objects, and its speed.
EVAL_SCENES ?= 12
eval-ncd: $(STAMP)
	$(VENV)/bin/ncd-bench datagen train_scenes --split test-seen --scenes $(EVAL_SCENES) --out $(TRAIN_DATA)-test-seen --workers 2
	$(VENV)/bin/ncd-bench datagen train_scenes --split test-novel --scenes $(EVAL_SCENES) --out $(TRAIN_DATA)-test-novel --workers 2
	$(VENV)/bin/ncd-bench eval-ncd --split seen=$(TRAIN_DATA)-test-seen --split novel=$(TRAIN_DATA)-test-novel --out out/ncd_eval
	$(VENV)/bin/ncd-bench eval-ncd --split seen=$(TRAIN_DATA)-test-seen --split novel=$(TRAIN_DATA)-test-novel --weights $(BODY_WEIGHTS) --out out/ncd_eval_body
	$(VENV)/bin/ncd-bench eval-ncd --split seen=$(TRAIN_DATA)-test-seen --split novel=$(TRAIN_DATA)-test-novel --weights $(EVIDENCE_WEIGHTS) --out out/ncd_eval_evidence
	$(PY) bench/bench_ncd.py --data $(TRAIN_DATA)-test-seen --json out/ncd_eval/speed.json

figures: $(STAMP)
	$(PY) bench/bench_world.py

# Style (ruff) and the layers: lint-imports checks the import contracts of pyproject.toml
# ([tool.importlinter]; docs/architecture.md). tests/test_layers.py runs them in `make test` too.
lint: $(STAMP)
	$(VENV)/bin/ruff check ncd_bench tests bench examples
	$(VENV)/bin/ruff format --check ncd_bench tests bench examples
	$(VENV)/bin/lint-imports

clean:
	rm -rf out .pytest_cache
