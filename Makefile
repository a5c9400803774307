# Every target creates .venv on its own when it is missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: demo test bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip

$(VENV)/.core: pyproject.toml | $(BIN)/python
	$(BIN)/pip install -e .
	touch $@

$(VENV)/.all: pyproject.toml | $(BIN)/python
	$(BIN)/pip install -e '.[dev,vision,distributed]'
	touch $@ $(VENV)/.core

demo: $(VENV)/.core
	$(BIN)/navtrade reproduce --quick --out out

# one pytest-xdist worker per core, each test file on one worker (README, development)
test: $(VENV)/.all
	$(BIN)/python -m pytest -n auto --dist loadfile

bench: $(VENV)/.all
	$(BIN)/python bench/run_all.py

clean:
	rm -rf $(VENV) out
