# Two commands for a fresh machine: `make demo` and `make test`.
SHELL := /bin/bash
VENV   := .venv
PY     := $(VENV)/bin/python
PYTEST_ARGS ?=
# pytest-xdist workers; each test file runs whole on one worker (its module fixtures once)
TEST_WORKERS ?= 2

.PHONY: setup test lint demo bench design shell clean

setup:
	@scripts/setup.sh

test: setup
	$(PY) -m pytest -q -ra -n $(TEST_WORKERS) --dist loadfile --durations=25 $(PYTEST_ARGS)

# ruff (lint, format check; ruff.toml) and mypy (setup.cfg [mypy]); CI runs it before the tests
lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy

demo: setup
	$(VENV)/bin/mannequin demo --out results/demo

bench: setup
	$(PY) -m bench --out results/bench

design: setup
	$(VENV)/bin/mannequin design

# A shell where the node executables and `mannequin` run.
shell: setup
	@echo "entering a shell with $(VENV) active (exit to leave)"; \
	bash --rcfile <(echo '. ~/.bashrc 2>/dev/null; . $(VENV)/bin/activate')

clean:
	rm -rf build install log results
