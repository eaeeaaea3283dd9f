# Two commands do all set-up on a fresh machine (python3, gcc and make are all they need):
#   make demo   - create the venv, install, and run the main job (the whole rig, 2 laps)
#   make test   - create the venv, install, and run the whole test suite (what .ci/run calls)
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin

# Every ROS process stays on loopback and logs inside the tree.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_LOG_DIR := $(CURDIR)/out/ros_log
export AMENT_PREFIX_PATH := $(CURDIR)/$(VENV)

SOURCES := $(shell find orca_estimator msg_adapters -name '*.py' -o -name '*.json' -o -name '*.dbc') \
	setup.py setup.cfg package.xml $(wildcard config/*.yaml) $(wildcard scripts/*)

.PHONY: demo demo-offline test lint bench accuracy closed-loop clean

# Foxglove's own bag decoders (npm), for the test that our bags open in Foxglove
FOXGLOVE := test/foxglove

$(VENV)/.deps: requirements.txt requirements-dev.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade "pip>=23"
	$(BIN)/pip install --quiet -r requirements-dev.txt
	touch $@

# Not editable: data_files (ament index, package.xml, config) must land in the venv.
$(VENV)/.installed: $(VENV)/.deps $(SOURCES)
	rm -rf build/lib build/bdist.* *.egg-info
	$(BIN)/pip install --quiet --no-deps --no-build-isolation --force-reinstall .
	# compile the filters' kernels into numba's cache, for the installed copy (-P: not this
	# tree, which the tests import) and for this tree
	$(BIN)/python -P -m orca_estimator.filters.compiled
	$(BIN)/python -m orca_estimator.filters.compiled
	touch $@

demo: $(VENV)/.installed
	$(BIN)/orca_rig --laps 2 --controller mpc

# the estimator alone on a simulated run, no ROS (what make demo was before the rig)
demo-offline: $(VENV)/.installed
	$(BIN)/orca_demo

$(FOXGLOVE)/node_modules/.installed: $(FOXGLOVE)/package.json $(FOXGLOVE)/package-lock.json
	@if command -v npm >/dev/null; then \
		npm ci --prefix $(FOXGLOVE) --no-audit --no-fund --loglevel=error && touch $@; \
	else echo "npm not found: test_foxglove.py will be skipped"; fi

test: $(VENV)/.installed $(FOXGLOVE)/node_modules/.installed
	$(BIN)/ruff check .
	$(BIN)/python -m pytest

lint: $(VENV)/.deps
	$(BIN)/ruff check .

bench: $(VENV)/.installed
	$(BIN)/python bench/bench_ekf_step.py

accuracy: $(VENV)/.installed
	$(BIN)/python bench/accuracy.py

closed-loop: $(VENV)/.installed
	$(BIN)/python bench/closed_loop.py

clean:
	rm -rf $(VENV) build out *.egg-info $(FOXGLOVE)/node_modules
