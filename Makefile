# make run   — set up .venv if missing, then the main job (launch/rlhf.py, the report's headline experiment)
# make test  — set up .venv if missing, then the test suite
# make bench — the benchmarks under launch/
VENV ?= .venv
PY := $(VENV)/bin/python
ARGS ?=

.PHONY: run test bench setup

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# torch first and pinned: a local CPU build; an unpinned torch would pull a multi-GB CUDA build.
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[test]'
	touch $@

run: setup
	$(PY) launch/rlhf.py $(ARGS)

test: setup
	$(PY) -m pytest -q $(ARGS)

bench: setup
	$(PY) launch/bench_sim.py $(ARGS)
