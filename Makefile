# Two entry points on a fresh machine: `make test` and `make reproduce`.
# Each builds .venv from environment.lock first (pip takes the CPU torch on this disk).
SHELL := /bin/bash
SCALE ?= default
# The run folder of `make reproduce`, results/SCALE/runs/RUN/ (empty: today's UTC date, so a rerun the same day resumes)
RUN ?=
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
# in the run folder of today under results/smoke/runs/ (figures too), so that CI runs the very
# path `make reproduce` takes.
smoke: $(STAMP)
	OMP_NUM_THREADS=1 $(BIN)/vgmr reproduce --scale smoke

# Every figure of SCALE from the committed episodes (results/SCALE/episodes/), into figures/: evaluates
# nothing, and warns of each file whose run record names other models or config than those loaded now.
figures: $(STAMP)
	$(BIN)/vgmr figures --scale $(SCALE) --no-eval

bench: $(STAMP)
	$(BIN)/vgmr bench

# Every training stage of SCALE (default: default), each skipped when up to date.
train: $(STAMP)
	$(BIN)/vgmr train all --scale $(SCALE)

play: $(STAMP)
	$(BIN)/vgmr play --seed 0 --out play

clean-venv:
	rm -rf $(VENV)

# Data, training, evaluation and every figure of SCALE in the run folder results/SCALE/runs/RUN/SCALE/,
# each step skipped when up to date (resumable): the run evaluates the models it trains, sets its stale
# episode files aside, and ends with each episode file beside the committed one.
reproduce: $(STAMP)
	$(BIN)/vgmr reproduce --scale $(SCALE) $(if $(RUN),--run $(RUN))
