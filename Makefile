# mopa-rl: `make quickstart` runs the main job, `make test` runs the tests; both set up first.
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
export MS_ASSET_DIR ?= $(CURDIR)/.maniskill
PYTEST_ARGS ?=

.PHONY: setup test test-fast quickstart lint format bench-env clean

setup:
	@bash scripts/setup.sh

test: setup
	$(PY) -m pytest $(PYTEST_ARGS)

# Everything but the slow tests (a quick check while developing).
test-fast: setup
	$(PY) -m pytest -m "not slow" $(PYTEST_ARGS)

quickstart: setup
	$(PY) scripts/quickstart.py

lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: setup
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

bench-env: setup
	$(PY) scripts/bench/env.py

clean:
	rm -rf .pytest_cache .ruff_cache quickstart_out bench_out
