# Grasp Console — the two commands a fresh machine needs:
#   make demo   set everything up, then run the console on the simulated arm
#   make test   set everything up, then lint, type-check and run the test suite
# Every prerequisite (Debian packages, the virtual environment, the web client)
# is installed here when missing; nothing relies on a hand-installed tool.

SHELL := /bin/bash
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

# Debian packages: EGL/Mesa for offscreen MuJoCo rendering on the CPU, Chromium for
# the browser tests, Node.js/npm for the web client build, PostgreSQL for the study
# store's tests (a private server they start themselves; no system service is used).
DEB_PACKAGES := libegl1 libegl-mesa0 libgl1-mesa-dri libgles2 chromium fonts-dejavu-core \
  postgresql

.PHONY: demo test test-long setup system-deps venv web lint typecheck pytest checkpoints clean help

help:
	@echo "make demo    run the console on the simulated arm with the shipped models"
	@echo "make test    lint, type-check and run the tests (sets everything up first)"
	@echo "make test-long  the same plus the experiment-scale tests (marked long)"

setup: system-deps venv web

system-deps:
	@missing=""; for p in $(DEB_PACKAGES); do \
	  dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	command -v npm >/dev/null 2>&1 || missing="$$missing nodejs npm"; \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages:$$missing"; \
	  if [ "$$(id -u)" != 0 ] && ! command -v sudo >/dev/null; then \
	    echo "error: need root (or sudo) to install:$$missing" >&2; exit 1; fi; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq --no-install-recommends $$missing; \
	fi

# --no-compile: Python compiles a module's bytecode the first time it is imported; compiling
# every file of torch and ray up front was half of the install's time (92 s → 50 s).
venv: $(VENV)/.stamp

$(VENV)/.stamp: pyproject.toml requirements.lock
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "error: $(PYTHON) not found" >&2; exit 1; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --disable-pip-version-check --no-compile -c requirements.lock \
	  -e '.[dev,cluster]'
	touch $@

web: $(VENV)/.stamp
	@if [ -f web/package.json ]; then $(MAKE) --no-print-directory web/dist/.stamp; fi

web/dist/.stamp: web/package.json web/package-lock.json $(shell find web/src web/index.html web/*.html web/vite.config.* web/tsconfig*.json -type f 2>/dev/null) $(wildcard server/wire/protocol.py)
	cd web && npm ci --no-audit --no-fund --loglevel=error
	cd web && npm run build
	touch $@

lint: venv
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: venv
	$(BIN)/mypy

# The suite on every core: each test file runs whole on one worker (its module fixtures
# are built once); tests that must not share a core with others live in one file. Each
# worker's thread pools get its share of the cores (tests/conftest.py).
PYTEST_JOBS ?= auto
PYTEST := $(BIN)/pytest -n $(PYTEST_JOBS) --dist loadfile
pytest: setup
	$(PYTEST)

# mypy (one core, about 40 s from a fresh clone) runs beside the suite, whose workers
# spend part of their time waiting on browsers, servers and child processes; its report
# follows the suite's, and either failing fails the target. The 15 slowest tests are
# listed, so a slow machine's log says where its time went.
test: setup lint
	@types=$$(mktemp); $(BIN)/mypy >"$$types" 2>&1 & mypy=$$!; \
	echo "$(PYTEST)   (mypy runs beside it)"; \
	$(PYTEST) --durations=15; tests=$$?; wait $$mypy; typed=$$?; \
	echo "$(BIN)/mypy"; cat "$$types"; rm -f "$$types"; \
	if [ $$tests != 0 ]; then echo "make test: the test suite failed" >&2; fi; \
	if [ $$typed != 0 ]; then echo "make test: mypy found errors" >&2; fi; \
	[ $$tests = 0 ] && [ $$typed = 0 ]

# The fuller tier: everything `make test` runs plus the tests marked `long` (experiment-scale
# runs, such as the quick preset end to end); `make test` checks the same behaviour at a
# smaller size.
test-long: setup lint typecheck
	$(BIN)/pytest -n $(PYTEST_JOBS) --dist loadfile -m 'long or not long'

demo: setup
	$(BIN)/grasp demo

# Retrain the shipped recognizers (models/checkpoints/{bmlp,bgru}) from scratch with the
# shipped backbone (EfficientNet-Lite0, ImageNet weights) at SHIP_SIZE, on the paper
# preset's dataset (the one `grasp experiment --preset paper` renders: 224 px, seed 0):
# BGRU on the GrTj training split, BMLP on it and the SyTj `val` reaches with camera
# randomisation (models/checkpoints/MODEL_CARD.md); early stopping on grtj_val. Fits
# their calibration networks and feature-density gates; prints the test table of the
# model card.
SHIP_DATA := data/paper
SHIP_SIZE := 160
SHIP_SPLITS := train,val,clean,ufbg,grtj_train,grtj_val,grtj_clean
checkpoints: venv
	$(BIN)/grasp sim dataset --preset paper --seed 0 --workers 2 \
	  --splits $(SHIP_SPLITS) --out $(SHIP_DATA)
	for m in bmlp bgru; do \
	  case $$m in bmlp) train="grtj_train,val --camera-randomization";; \
	    *) train=grtj_train;; esac; \
	  $(BIN)/grasp train --model $$m --data $(SHIP_DATA) --train-split $$train \
	    --val-split grtj_val --seed 0 --input-size $(SHIP_SIZE) \
	    --out models/checkpoints/$$m --overwrite && \
	  $(BIN)/grasp calibrate --run models/checkpoints/$$m --data $(SHIP_DATA) --split grtj_val && \
	  $(BIN)/grasp density --run models/checkpoints/$$m --data $(SHIP_DATA) && \
	  $(BIN)/grasp evaluate --run models/checkpoints/$$m --data $(SHIP_DATA) \
	    --splits grtj_clean,clean,ufbg || exit 1; \
	done

clean:
	rm -rf $(VENV) web/node_modules web/dist .mypy_cache .ruff_cache .pytest_cache
