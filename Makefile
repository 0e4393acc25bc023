# The README's two commands: `make demo` (the main job) and `make test` (the test suite).
# Both create or reuse the virtual environment in $(VENV) and install what they need.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.sb3-rtw-installed
PYTEST_WORKERS ?= 2

.PHONY: demo demo-quick test lint format bench install clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade pip

$(STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install -e ".[dev,commonroad,ray]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/sb3-rtw demo

demo-quick: $(STAMP)
	$(VENV)/bin/sb3-rtw demo --quick

test: $(STAMP)
	$(PY) -m pytest -n $(PYTEST_WORKERS) -q tests

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: $(STAMP)
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

bench: $(STAMP)
	$(PY) benchmarks/bench_scoring.py
	$(PY) benchmarks/bench_train.py
	$(PY) benchmarks/bench_learning.py

clean:
	rm -rf $(VENV) build *.egg-info runs
