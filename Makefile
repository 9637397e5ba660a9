# Quickstart: `make demo` and `make test`. Both create or refresh .venv first.
# torch==2.13.0 on the same pip command line makes pip take the CPU wheel on these machines instead of a
# multi-GB CUDA build; elsewhere it is an ordinary pin a GPU user can drop (`pip install -e ".[dev]"`).
# The demo needs the package only; the tests also need the dev extras (pytest, Ray, av2, pyrvo, Playwright).
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(VENV)/bin/pip install --quiet torch==2.13.0

.PHONY: venv install install-dev demo test clean-data

venv:
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)

install: venv
	$(PIP) -e .

install-dev: venv
	$(PIP) -e ".[dev]"

demo: install
	$(PY) -m wm_bench.cli.demo
	$(PY) study.py study=demo

# The suite on TEST_WORKERS processes (pytest-xdist), as many as CI's cores: from a fresh clone (numba's
# cache cold) one process took 12 minutes, two take 8 (README). TEST_WORKERS=0 runs it in this process.
TEST_WORKERS ?= 2

test: install-dev
	$(PY) -m pytest -n $(TEST_WORKERS)

clean-data:
	rm -rf data/demo
