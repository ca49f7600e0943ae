# The commands a person types. Everything installs into .venv from nothing.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
# Installed first so the package's torch requirement is already met (a bare `torch` may pull a CUDA build).
TORCH ?= torch==2.13.0
STAMP := $(VENV)/.installed
# One torch thread is fastest on this 2-core machine (see README, Benchmarks).
export OMP_NUM_THREADS ?= 1

.PHONY: install test train bench lint tensorboard clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade pip
	$(PY) -m pip install "$(TORCH)"
	$(PY) -m pip install -e ".[dev,zoo]"
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(PY) -m pytest tests

train: $(STAMP)
	$(PY) -m sb3_maml.train

bench: $(STAMP)
	$(PY) benchmarks/env_speed.py

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

tensorboard: $(STAMP)
	$(VENV)/bin/tensorboard --logdir runs

clean:
	rm -rf $(VENV) build *.egg-info
