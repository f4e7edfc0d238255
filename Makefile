# Every target creates and fills .venv itself, so a fresh clone with only Python 3.11 works.
PYTHON ?= $(shell command -v python3.11 2>/dev/null || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test test-slow test-all lint typecheck bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

## The demo: a seeded set of random collision-leading scenarios, avoided; writes out/demo/*.png
demo: $(STAMP)
	$(VENV)/bin/sitl scenarios --layout examples/layouts/set_c.yaml --n 10 --seed 1 --plot out/demo

## The lean tier: unit, property and fast simulation tests (not the slow end-to-end ones)
test: $(STAMP)
	$(PY) -m pytest -q -m "not slow" -n 2

## The slow tier: JSBSim flights, real MAVLink clients, end-to-end device links
test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow -n 2

test-all: test test-slow

lint: $(STAMP)
	$(VENV)/bin/ruff check .

## Static types: mypy over the companion and the SITL (settings in pyproject.toml)
typecheck: $(STAMP)
	$(VENV)/bin/mypy companion sitl

bench: $(STAMP)
	$(PY) benchmarks/core.py

clean:
	rm -rf $(VENV) out .pytest_cache .hypothesis
