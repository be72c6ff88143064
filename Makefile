# mopa-rl: `make quickstart` runs the main job, `make test` runs the tests; both set up first.
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
export MS_ASSET_DIR ?= $(CURDIR)/.maniskill
PYTEST_ARGS ?=

.PHONY: setup test test-fast quickstart lint format bench-env wheel clean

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

# dist/mopa_rl-<version>-py3-none-any.whl (configs inside; console commands mopa-train, ...):
# install it with `pip install -c constraints.txt dist/mopa_rl-*.whl` after torch==2.13.0.
# build/ is removed before and after: setuptools would otherwise ship stale files left in it.
wheel: setup
	rm -rf build
	$(PY) -m pip wheel --no-deps --no-build-isolation -q -w dist .
	rm -rf build

clean:
	rm -rf .pytest_cache .ruff_cache quickstart_out bench_out build dist
