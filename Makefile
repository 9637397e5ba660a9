# Quickstart: `make demo` and `make test`. Both create or refresh .venv first.
# torch==2.13.0 on the same pip command line makes pip take the CPU wheel on these machines instead of a
# multi-GB CUDA build; elsewhere it is an ordinary pin a GPU user can drop (`pip install -e ".[dev]"`).
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
PIP_INSTALL := $(VENV)/bin/pip install --quiet torch==2.13.0 -e ".[dev]"

.PHONY: install demo test clean-data

install:
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP_INSTALL)

demo: install
	$(PY) -m wm_bench.cli.demo
	$(PY) study.py study=demo

test: install
	$(PY) -m pytest

clean-data:
	rm -rf data/demo
