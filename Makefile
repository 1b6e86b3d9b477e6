# Wreath: every set-up step lives here, so a fresh machine needs only python3 (>= 3.11) and make.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
# A stable PyTensor compile cache keeps PyMC's first compile (~14 s) out of repeated runs.
export PYTENSOR_FLAGS ?= base_compiledir=$(CURDIR)/.cache/pytensor
export MPLBACKEND ?= Agg

.PHONY: demo test bench install clean

$(BIN)/python:
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "wreath needs Python >= 3.11, found " + sys.version.split()[0])'
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

# `wreath compile`: numba compiles the kernels once, into its cache beside the sources
$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e .
	$(BIN)/wreath compile
	@touch $@

$(VENV)/.installed-test: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e '.[test]'
	$(BIN)/wreath compile
	@touch $@ $(VENV)/.installed

$(VENV)/.installed-bench: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e '.[test,bench]'
	$(BIN)/wreath compile
	@touch $@ $(VENV)/.installed $(VENV)/.installed-test

install: $(VENV)/.installed

demo: $(VENV)/.installed
	$(BIN)/wreath demo

test: $(VENV)/.installed-test
	$(BIN)/python -m pytest

bench: $(VENV)/.installed-bench
	$(BIN)/python bench/perception.py
	$(BIN)/python bench/accuracy.py
	$(BIN)/python bench/ransac_vs_peers.py

clean:
	rm -rf $(VENV) .cache .pytest_cache build *.egg-info
