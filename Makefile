# Both targets work on a fresh machine: they create .venv and install the project first.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin

$(BIN)/groundstation: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test,bench]'
	touch $@

.PHONY: demo test lint bench
demo: $(BIN)/groundstation
	$(BIN)/groundstation demo --out runs/demo

test: $(BIN)/groundstation
	$(BIN)/python -m pytest -n 2 -q

lint: $(BIN)/groundstation
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/lint-imports

bench: $(BIN)/groundstation
	$(BIN)/python -m bench
