# The two Quick-start commands: `make run` (setup + the main job on the embedded default) and
# `make test` (setup + the test suite). `.ci/run` calls `make test`.
PY := .venv/bin/python
export MUJOCO_GL ?= egl

.PHONY: setup run test test-all lint

setup:
	bash scripts/setup.sh

run: setup
	$(PY) -m otter_exp $(ARGS)

test: setup
	$(PY) -m ruff check .
	$(PY) -m pytest -q $(PYTEST_ARGS)

test-all: setup
	$(PY) -m pytest -q -m "slow or not slow"

lint: setup
	$(PY) -m ruff check .
