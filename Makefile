# One-command set-up: every target creates the virtual environment it needs.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: run test bench dist clean

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -c constraints.txt -e ".[dev]"
	touch $(STAMP)

## Install, then run the default experiment (CPU, minutes) and print its evaluation table.
run: $(STAMP)
	$(PY) -m spacemarl.run $(ARGS)

## Install, then run the test suite.
test: $(STAMP)
	$(PY) -m pytest -n 2 --durations=15 $(ARGS)

## Install, then run the benchmarks.
bench: $(STAMP)
	$(PY) benchmarks/env_throughput.py

## Install, then build the wheel and the sdist into dist/ (from the installed setuptools, no downloads).
dist: $(STAMP)
	$(PY) -m build --no-isolation --outdir dist .

clean:
	rm -rf $(VENV) outputs multirun dist build
