# mopa-rl: `make quickstart` runs the main job, `make test` runs the tests; both set up first.
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
export MS_ASSET_DIR ?= $(CURDIR)/.maniskill
PYTEST_ARGS ?= --durations=30
# Test processes (pytest-xdist; whole files per process, so module fixtures are built once),
# each on one torch thread: 2 on the 2-core machines. PYTEST_WORKERS=0 runs in this process.
PYTEST_WORKERS ?= 2
PYTEST_PARALLEL = $(if $(filter 0,$(PYTEST_WORKERS)),,-n $(PYTEST_WORKERS) --dist loadfile)

.PHONY: setup test test-fast quickstart lint format bench-env wheel clean

setup:
	@bash scripts/setup.sh

test: setup
	OMP_NUM_THREADS=$${OMP_NUM_THREADS:-1} $(PY) -m pytest $(PYTEST_PARALLEL) $(PYTEST_ARGS)

# Everything but the slow tests (a quick check while developing).
test-fast: setup
	OMP_NUM_THREADS=$${OMP_NUM_THREADS:-1} $(PY) -m pytest $(PYTEST_PARALLEL) -m "not slow" $(PYTEST_ARGS)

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
