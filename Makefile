# Set-up is part of every target: a missing .venv is created and the project installed into it,
# from the lock (requirements.lock: the exact, hash-checked versions of the tested environment).
# `make test LOCK=` installs from pyproject.toml's ranges instead (a platform the lock does not cover).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
LOCK ?= requirements.lock
LOCKVENV := .venv-lock

.PHONY: demo test test-slow bench lint clean paper-tables lock

$(STAMP): pyproject.toml $(LOCK)
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
ifneq ($(strip $(LOCK)),)
	$(BIN)/python -m pip install --quiet --require-hashes --no-deps -r $(LOCK)
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	$(BIN)/python -m pip check
else
	$(BIN)/python -m pip install --quiet -e '.[dev]'
endif
	touch $(STAMP)

# Refresh the lock to the newest versions pyproject.toml's ranges admit, reinstall from it and run the
# tests. Commit requirements.lock only when they pass.
lock:
	test -x $(LOCKVENV)/bin/pip-compile || ($(PY) -m venv $(LOCKVENV) && $(LOCKVENV)/bin/python -m pip install --quiet pip-tools==7.7.0)
	CUSTOM_COMPILE_COMMAND="make lock" $(LOCKVENV)/bin/pip-compile --quiet --upgrade --extra dev --extra pybullet --generate-hashes --strip-extras --allow-unsafe \
		--no-emit-find-links --no-emit-index-url --no-emit-trusted-host --output-file requirements.lock pyproject.toml
	rm -rf $(VENV)
	$(MAKE) test

# The demo: pictures of the objects and hands, a small dataset (the cracker box, five hands, 10 grasps
# each), a short training, the evaluation report, grasp transfer and pose + pick tests
# (all in outputs/demo/eval/index.html).
demo: $(STAMP)
	$(BIN)/ngdata demo out=outputs/demo grasp_n=0
	$(BIN)/ngdata build preset=demo
	$(BIN)/ngmodel train experiment=demo out=outputs/demo/train
	$(BIN)/ngmodel eval checkpoint=outputs/demo/train out=outputs/demo/eval infer.iterations=300 infer.samples=2000 chamfer.queries=50000
	$(BIN)/ngmodel transfer checkpoint=outputs/demo/train out=outputs/demo/eval
	$(BIN)/ngmodel pose checkpoint=outputs/demo/train out=outputs/demo/eval poses=5
	@echo "demo report: outputs/demo/eval/index.html (dataset card: outputs/demo/dataset/dataset.zarr/README.md)"

test: $(STAMP)
	$(BIN)/python -m pytest -q

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow

bench: $(STAMP)
	$(BIN)/python bench/geometry.py --out bench/results/geometry.json
	$(BIN)/python bench/sampler.py --out bench/results
	$(BIN)/python bench/build.py --out bench/results/build.json
	$(BIN)/python bench/train.py   # bf16 variants with AMX, fp32 decoder sizes without

# The paper's Table 1 and the Table 2 analog over the seven objects, one object after another:
# build its store, train, evaluate, then the pose + pick test (with each estimator, conf/estimator/)
# and grasp transfer; then one joined table in $(TABLES). Resumable: a step whose output exists is skipped, and an interrupted training
# resumes from its last.ckpt. `make paper-tables OBJECTS="soup_can" EXP=cpu_fp32 WORKERS=2`.
# EXP defaults to `cpu` where the CPU computes bf16 natively (AMX or AVX512-BF16), else `cpu_fp32`.
OBJECTS ?= cracker_box soup_can mustard_bottle pudding_box gelatin_box potted_meat_can bleach_cleanser
EXP ?= $(shell grep -qsE 'amx_tile|avx512_bf16' /proc/cpuinfo && echo cpu || echo cpu_fp32)
WORKERS ?= 2
POSES ?= 20
# Evaluation settings beyond the paper's protocol: on a CPU, 2,048 inference samples per iteration
# instead of 8,000 (a quarter of the time; docs/training.md, "Deviations"). EVAL= for the paper's.
EVAL ?= infer.samples=2048
# Build settings beyond the paper preset for the CPU experiments: a quarter of the SDF samples in a
# shell around the hand (sdf.shell_fraction; docs/training.md, "Deviations"). BUILD= for the paper's.
BUILD ?= $(if $(filter cpu cpu_fp32,$(EXP)),sdf.shell_fraction=0.25)
ROOT ?= outputs
# The build preset (conf/preset/): `paper` is the paper's dataset; `demo` (10 grasps per hand) is the
# reduced scale that fits all seven objects into a few hours of two CPU cores (docs/results.md says which).
PRESET ?= paper
# The pose + pick runs per object (the rules below): tabletop clean, grid clean, paper clean, paper
# realistic, tabletop realistic.
POSE_RUNS ?= pose.json pose_grid/pose.json pose_paper/pose.json pose_paper_real/pose.json pose_real/pose.json
# Training settings beyond the experiment's (e.g. TRAIN=trainer.threads=1 beside `make -j2`).
TRAIN ?=
DATA := $(ROOT)/datasets
RUNS := $(ROOT)/train/$(EXP)
TABLES := $(ROOT)/table/$(EXP)

# The realistic observation for Table 2 (docs/downstream.md, "What the camera sees"), fixed before any run.
REAL ?= observation=kinect object_scale_sigma=0.02 object_bump_m=0.002 rest_by_drop=true

paper-tables: $(foreach o,$(OBJECTS),$(foreach p,$(POSE_RUNS),$(RUNS)/$(o)/eval/$(p)) $(RUNS)/$(o)/eval/transfer.json)
	$(BIN)/ngmodel table $(foreach o,$(OBJECTS),$(RUNS)/$(o)/eval) out=$(TABLES)
	@echo "tables: $(TABLES)/table.md"

# Every file below is a finished step's output: never delete one as an intermediate.
.SECONDARY:

$(DATA)/%/build_summary.json: | $(STAMP)
	$(BIN)/ngdata build preset=$(PRESET) 'objects=[$*]' out=$(DATA)/$* build.workers=$(WORKERS) $(BUILD)

$(RUNS)/%/checkpoints/final.ckpt: $(DATA)/%/build_summary.json | $(STAMP)
	$(BIN)/ngmodel train experiment=$(EXP) object=$* dataset=$(DATA)/$*/dataset.zarr out=$(RUNS)/$* \
		trainer.checkpoint_every=5 $(TRAIN) $(if $(wildcard $(RUNS)/$*/checkpoints/last.ckpt),resume=last)

$(RUNS)/%/eval/results.json: $(RUNS)/%/checkpoints/final.ckpt | $(STAMP)
	$(BIN)/ngmodel eval checkpoint=$(RUNS)/$* $(EVAL)

$(RUNS)/%/eval/pose.json: $(RUNS)/%/eval/results.json | $(STAMP)
	$(BIN)/ngmodel pose checkpoint=$(RUNS)/$* poses=$(POSES)

# the same trials with the paper's grid search on the object term alone (ngmodel table shows both)
$(RUNS)/%/eval/pose_grid/pose.json: $(RUNS)/%/eval/results.json | $(STAMP)
	$(BIN)/ngmodel pose checkpoint=$(RUNS)/$* poses=$(POSES) estimator=grid out=$(RUNS)/$*/eval/pose_grid

# the paper's method alone, on the clean and on the realistic observation; the tabletop estimator on the realistic one
$(RUNS)/%/eval/pose_paper/pose.json: $(RUNS)/%/eval/results.json | $(STAMP)
	$(BIN)/ngmodel pose checkpoint=$(RUNS)/$* poses=$(POSES) estimator=paper out=$(RUNS)/$*/eval/pose_paper

$(RUNS)/%/eval/pose_paper_real/pose.json: $(RUNS)/%/eval/results.json | $(STAMP)
	$(BIN)/ngmodel pose checkpoint=$(RUNS)/$* poses=$(POSES) estimator=paper $(REAL) out=$(RUNS)/$*/eval/pose_paper_real

$(RUNS)/%/eval/pose_real/pose.json: $(RUNS)/%/eval/results.json | $(STAMP)
	$(BIN)/ngmodel pose checkpoint=$(RUNS)/$* poses=$(POSES) $(REAL) out=$(RUNS)/$*/eval/pose_real

$(RUNS)/%/eval/transfer.json: $(RUNS)/%/eval/results.json | $(STAMP)
	$(BIN)/ngmodel transfer checkpoint=$(RUNS)/$*

lint: $(STAMP)
	$(BIN)/ruff check ngdata ngmodel tests bench tools

clean:
	rm -rf $(VENV) $(LOCKVENV) build *.egg-info
