# Every target creates .venv when it is missing and installs the project into it.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# The test suite in two processes (pytest-xdist), one per core of the project's machines: its
# end-to-end tests start processes of their own. worksteal hands a process that runs out of tests
# some of the other's, so neither waits on the other at the end.
PARALLEL := -n 2 --dist worksteal

.PHONY: demo test test-fast lint format bench clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# torch first, pinned to the CPU build that lies on the project's machines.
	$(PY) -m pip install --quiet "torch==2.13.0"
	$(PY) -m pip install --quiet -e ".[dev,zoo,ray]"
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/safeneg-bench demo

test: $(STAMP)
	$(PY) -m pytest -q $(PARALLEL)

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: $(STAMP)
	$(VENV)/bin/ruff check --fix .
	$(VENV)/bin/ruff format .

test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not slow" $(PARALLEL)

bench: $(STAMP)
	$(PY) -m pytest -q benchmarks --benchmark-only --benchmark-columns=mean,stddev,rounds

clean:
	rm -rf $(VENV) build *.egg-info
