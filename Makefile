# Two entry points (see README): `make repro` runs the whole DAG, `make test` runs the checks.
# Both bootstrap .venv on first use: torch's CPU wheel first, then the pinned lock file.
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.satavoid-installed
PYTHON ?= python3

.PHONY: venv repro test lint smoke bench clean-venv tracking-server tracking-server-stop sweep-smoke bench-sweep

$(STAMP): pyproject.toml requirements.lock
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -r requirements.lock
	$(BIN)/pip install -q --no-deps -e .
	touch $(STAMP)

venv: $(STAMP)

# the whole DAG, independent stages at the same time (satavoid repro: `dvc repro` of each
# stage, JOBS at once; the same outputs and dvc.lock as a plain `dvc repro`)
JOBS ?= $(shell nproc)

repro: $(STAMP)
	PATH="$(abspath $(BIN)):$$PATH" $(BIN)/satavoid repro --jobs $(JOBS)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

# one pytest worker per core (pytest-xdist), each test file on one worker (module fixtures
# built once); PYTEST_WORKERS=0 runs them in this process
PYTEST_WORKERS ?= auto

test: $(STAMP)
	$(BIN)/ruff check .
	PATH="$(abspath $(BIN)):$$PATH" $(BIN)/pytest -q -n $(PYTEST_WORKERS) --dist loadfile

bench: $(STAMP)
	$(BIN)/python benchmarks/propagation.py

# a local PostgreSQL + MLflow server on 127.0.0.1 for sweeps (docs/sweeps.md); prints the URI
tracking-server: $(STAMP)
	$(BIN)/python -m satavoid.sweep.server start --dir .cache/tracking

tracking-server-stop: $(STAMP)
	$(BIN)/python -m satavoid.sweep.server stop --dir .cache/tracking

sweep-smoke: $(STAMP)
	PATH="$(abspath $(BIN)):$$PATH" $(BIN)/satavoid sweep sweeps/smoke.yaml

bench-sweep: $(STAMP)
	PATH="$(abspath $(BIN)):$$PATH" $(BIN)/python benchmarks/sweep_scaling.py

clean-venv:
	rm -rf $(VENV)
