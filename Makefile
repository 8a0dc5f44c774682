# Two entry points on a fresh machine: `make test` and `make reproduce`.
# Each builds .venv from environment.lock first (pip takes the CPU torch on this disk).
SHELL := /bin/bash
SCALE ?= default
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl
export HF_HUB_OFFLINE := 1
export TOKENIZERS_PARALLELISM := false

.PHONY: venv test smoke figures bench train play reproduce clean-venv

venv: $(STAMP)

$(STAMP): environment.lock pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -r environment.lock
	$(BIN)/pip install --quiet --no-deps --no-build-isolation -e .
	touch $@

# The test suite, then `make reproduce` at smoke scale (every notebook through papermill).
test: $(STAMP)
	$(BIN)/ruff check src tests notebooks experiments
	$(BIN)/python -m pytest -q
	$(MAKE) smoke
	@echo "status of the committed default results (informative: a recipe change lands before its retraining):"
	-$(BIN)/vgmr status --scale default

# `make reproduce` at smoke: a tiny trained pipeline, then every notebook with tiny evaluations,
# under results/smoke/ (figures too), so that CI runs the very path `make reproduce` takes.
smoke: $(STAMP)
	OMP_NUM_THREADS=1 $(BIN)/vgmr reproduce --scale smoke

# Every figure of SCALE from the trained (else the shipped) models: evaluates only the episodes missing.
figures: $(STAMP)
	$(BIN)/vgmr figures --scale $(SCALE)

bench: $(STAMP)
	$(BIN)/vgmr bench

# Every training stage of SCALE (default: default), each skipped when up to date.
train: $(STAMP)
	$(BIN)/vgmr train all --scale $(SCALE)

play: $(STAMP)
	$(BIN)/vgmr play --seed 0 --out play

clean-venv:
	rm -rf $(VENV)

# Data, training, evaluation and every figure of SCALE, each stage skipped when up to date (resumable).
reproduce: $(STAMP)
	$(BIN)/vgmr reproduce --scale $(SCALE)
