# Each target wraps a command you could type yourself.
SHELL := /bin/bash
.SHELLFLAGS := -o pipefail -c
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp

.PHONY: setup demo test test-fast lint format bench clean

setup: $(STAMP)

# torch==2.13.0 is pinned in pyproject.toml: its CPU wheel is on this machine's disk.
# The machine's pip config prints one harmless "Location ... is ignored" line per package.
$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(VENV)/bin/pip install --quiet -e '.[dev]' 2>&1 | { grep -v "is ignored" || true; }
	$(PY) -c "import torch, ray, mlflow, webdataset, cv2" # fail here, not later, if install broke
	touch $(STAMP)

demo: setup
	$(PY) jobs/demo.py

test: setup
	$(PY) -m ruff check models ingest pipeline jobs tests infra
	$(PY) -m pytest -q

test-fast: setup
	$(PY) -m pytest -q -m "not slow and not ray"

lint: setup
	$(PY) -m ruff check models ingest pipeline jobs tests infra
	$(PY) -m ruff format --check models ingest pipeline jobs tests infra

format: setup
	$(PY) -m ruff format models ingest pipeline jobs tests infra

bench: setup
	$(PY) jobs/benchmark.py model
	$(PY) jobs/benchmark.py synth
	$(PY) jobs/benchmark.py metrics
	$(PY) jobs/benchmark.py dedup
	$(PY) jobs/benchmark.py ingest
	$(PY) jobs/benchmark.py loader
	$(PY) jobs/benchmark.py train
	$(PY) jobs/benchmark.py infer

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache .ruff_cache
