# hexfdi: two commands do everything on a fresh machine: `make run` and `make test`.
SHELL := /bin/bash
PY ?= python3
VENV := .venv
STAMP := $(VENV)/.installed
export PATH := $(CURDIR)/$(VENV)/bin:$(PATH)
export DVC_NO_ANALYTICS := 1
export MLFLOW_DISABLE_TELEMETRY := true
PYTEST_ARGS ?=
# pytest-xdist workers: the 2 cores (the shared tiny pipeline builds beside them: docs/testing.md)
TEST_WORKERS ?= 2
EXPS_ARGS ?=

.PHONY: setup run test test-quick bench ui exps study wheel clean

setup: $(STAMP)

# The venv is rebuilt from the lock when the lock or the package metadata changes.
$(STAMP): requirements.lock pyproject.toml
	test -x $(VENV)/bin/python || $(PY) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --quiet --upgrade pip
	$(VENV)/bin/python -m pip install --quiet -r requirements.lock
	$(VENV)/bin/python -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

# The main job: simulate the default flights, train, evaluate and track (DVC decides what reruns).
run: setup
	test -d .dvc || dvc init --quiet
	dvc repro

test: setup
	$(VENV)/bin/python -m pytest -q -n $(TEST_WORKERS) --dist worksteal $(PYTEST_ARGS)

# The edit loop: every test but the slow end-to-end ones (the shared pipeline, servers, wheels).
test-quick: setup
	$(VENV)/bin/python -m pytest -q -n $(TEST_WORKERS) --dist worksteal -m "not slow" $(PYTEST_ARGS)

bench: setup
	$(VENV)/bin/python -m bench.run

ui: setup
	@$(VENV)/bin/python -c 'import json; print("runs with the headline columns: http://127.0.0.1:5000/" + json.load(open("reports/mlflow.json"))["ui_path"])' 2>/dev/null || true
	$(VENV)/bin/mlflow ui --host 127.0.0.1 --port 5000 --backend-store-uri "sqlite:///$(CURDIR)/mlflow.db"

# The DVC experiments side by side: the headline numbers and the params that differ as rows, the experiments as
# columns, in blocks as wide as the terminal (pipeline/reports/exps.py; EXPS_ARGS go to `dvc exp show`, e.g. -A).
exps: setup
	$(VENV)/bin/python -m pipeline.reports.exps $(EXPS_ARGS)

# The robustness study: each params `study.variants` entry as the DVC experiment study-<variant> (after `make run`
# and a commit: an experiment's baseline is the commit) -> reports/study.md.
study: setup
	$(VENV)/bin/python -m pipeline.stages.study

# The vehicle's distribution: dist/hexfdi_runtime-<version>-py3-none-any.whl, the numpy-only
# hexfdi_runtime package alone with its command hexfdi-runtime (tools/build_runtime_wheel.py).
wheel: setup
	$(VENV)/bin/python tools/build_runtime_wheel.py --out dist

clean:
	rm -rf data/raw/sim data/interim data/processed models dvc_plots .pytest_cache
