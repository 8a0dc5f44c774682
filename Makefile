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

.PHONY: venv test bench train play reproduce clean-venv

venv: $(STAMP)

$(STAMP): environment.lock pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -r environment.lock
	$(BIN)/pip install --quiet --no-deps --no-build-isolation -e .
	touch $@

test: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python -m vgmr.bench

# Every training stage of SCALE (default: default), each skipped when up to date.
train: $(STAMP)
	$(BIN)/vgmr train all --scale $(SCALE)

play: $(STAMP)
	$(BIN)/vgmr play --seed 0 --out play

clean-venv:
	rm -rf $(VENV)

# Stages land issue by issue; until the pipeline is complete this says what is missing.
reproduce: $(STAMP)
	$(BIN)/python -m vgmr.reproduce --scale $(SCALE)
