# The README's two commands: `make demo` (the main job) and `make test` (the test suite).
# Both create or reuse the virtual environment in $(VENV) and install what they need.
# For the exact stack the published figures were measured with: PIP_CONSTRAINT=constraints.txt make test
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.sb3-rtw-installed
PYTEST_WORKERS ?= 2

.PHONY: demo demo-quick test wheel-check lint format bench install clean clean-kernels

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade pip

$(STAMP): pyproject.toml constraints.txt | $(PY)
	$(PY) -m pip install -e ".[dev,commonroad,ray]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/sb3-rtw demo

demo-quick: $(STAMP)
	$(VENV)/bin/sb3-rtw demo --quick

test: $(STAMP)
	$(PY) -m pytest -n $(PYTEST_WORKERS) -q tests

# the package as a user installs it: sdist -> wheel -> fresh venv, every module imported, demo and recipes run
wheel-check: $(STAMP)
	BUILD_PY=$(PY) bash .ci/wheel_check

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

# numba's on-disk caches of the scorer's kernels (keyed by source file, not by kernels.jit's options)
clean-kernels:
	find envs -name '*.nbi' -delete -o -name '*.nbc' -delete

clean: clean-kernels
	rm -rf $(VENV) build dist *.egg-info runs
