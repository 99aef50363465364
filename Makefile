# Two commands for a fresh machine: `make demo` and `make test`.
SHELL := /bin/bash
VENV   := .venv
PY     := $(VENV)/bin/python
PYTEST_ARGS ?=
# pytest-xdist workers; each test file runs whole on one worker (its module fixtures once)
TEST_WORKERS ?= 2
# on a robot PC (ROS 2 Jazzy installed) the commands run in ROS's environment and the colcon install's
ROS_ENV := $(if $(wildcard /opt/ros/jazzy/setup.bash),set +u; source /opt/ros/jazzy/setup.bash; source install/setup.bash; set -u;,)

.PHONY: setup test lint demo bench design shell clean

setup:
	@scripts/setup.sh

test: setup
	$(ROS_ENV) $(PY) -m pytest -q -ra -n $(TEST_WORKERS) --dist loadfile --durations=25 $(PYTEST_ARGS)

# ruff (lint, format check; ruff.toml) and mypy (setup.cfg [mypy]); CI runs it before the tests
lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy

demo: setup
	$(ROS_ENV) $(PY) -m mannequin.cli.main demo --out results/demo

bench: setup
	$(ROS_ENV) $(PY) -m bench --out results/bench

design: setup
	$(ROS_ENV) $(PY) -m mannequin.cli.main design

# A shell where the node executables and `mannequin` run.
shell: setup
	@echo "entering a shell with $(VENV) active (exit to leave)"; \
	bash --rcfile <(echo '. ~/.bashrc 2>/dev/null; . $(VENV)/bin/activate')

clean:
	rm -rf build install log results
