# Set-up is part of every target: a missing .venv is created and the project installed into it.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-slow bench lint clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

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

lint: $(STAMP)
	$(BIN)/ruff check ngdata ngmodel tests bench

clean:
	rm -rf $(VENV) build *.egg-info
