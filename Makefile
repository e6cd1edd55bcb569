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
	$(BIN)/robot-app sim show --garment tshirt --difficulty hard --seed 3 --out scene.png
	$(BIN)/robot-app sim pull --garment tshirt --difficulty hard --seed 3 --x 250 --y 400 --theta 120 --distance 0.15 --out pull.png

test: setup
	$(BIN)/python -m pytest -q

test-fast: setup
	$(BIN)/python -m pytest -q -m "not slow"

bench: setup
	$(BIN)/robot-app bench sim --samples 20 --workers 2

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache
