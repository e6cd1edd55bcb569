# Quickstart: `make trial` runs the main job on the simulated cell,
# `make test` runs the tests. Each sets up what it needs first.
VENV := .venv
BIN := $(VENV)/bin
export MUJOCO_GL ?= egl

.PHONY: setup trial test test-fast bench clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml scripts/setup.sh
	bash scripts/setup.sh

trial: setup
	$(BIN)/robot-app run-trial --garment tshirt

test: setup
	$(BIN)/python -m pytest -q -n 2

test-fast: setup
	$(BIN)/python -m pytest -q -n 2 -m "not slow"

bench: setup
	$(BIN)/robot-app bench sim --samples 20 --workers 2

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache
