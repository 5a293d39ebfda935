# loopgnn_ros: the two commands a fresh machine needs are `make demo` and `make test`.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.loopgnn-setup
IFACE_STAMP := $(VENV)/.loopgnn-interfaces
export HOME ?= /root
export ROS_LOG_DIR ?= $(CURDIR)/.ros_log
export PYTHONDONTWRITEBYTECODE := 1

.PHONY: setup interfaces test lint typecheck pytest demo clean

setup: $(STAMP) $(IFACE_STAMP)

$(STAMP): requirements.txt setup.py setup.cfg package.xml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -r requirements.txt
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	@touch $@

$(IFACE_STAMP): $(STAMP) scripts/build_interfaces.sh $(wildcard interfaces/*/msg/*.msg interfaces/*/srv/*.srv) $(wildcard interfaces/*/CMakeLists.txt)
	bash scripts/build_interfaces.sh $(VENV)
	@touch $@

interfaces: $(IFACE_STAMP)

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: setup
	$(BIN)/mypy

pytest: setup
	OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 $(BIN)/python -m pytest

test: setup lint typecheck pytest

demo: setup
	$(BIN)/loopgnn demo

clean:
	rm -rf $(VENV) build .ros_log .pytest_cache .mypy_cache .ruff_cache
