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

demo: $(STAMP)
	$(BIN)/ngdata demo out=outputs/demo

test: $(STAMP)
	$(BIN)/python -m pytest -q

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow

bench: $(STAMP)
	$(BIN)/python bench/geometry.py --out bench/results/geometry.json
	$(BIN)/python bench/sampler.py --out bench/results

lint: $(STAMP)
	$(BIN)/ruff check ngdata ngmodel tests bench

clean:
	rm -rf $(VENV) build *.egg-info
