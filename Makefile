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

# The console's browser tests drive Chromium from the distribution's packages (never a download).

# Two passes: everything else two at a time, then the tests marked "solo" (the decentralised
# flights, five agent processes each, and the browser beside a flight) alone, so that no other
# test competes with them for the two cores.
test: $(BIN)/groundstation chromium
	$(BIN)/python -m pytest -n 2 -q -m "not solo"
	$(BIN)/python -m pytest -q -m solo

.PHONY: chromium
chromium:
	@command -v chromium >/dev/null || command -v chromium-browser >/dev/null || \
		(apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium)

lint: $(BIN)/groundstation
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/lint-imports

bench: $(BIN)/groundstation
	$(BIN)/python -m bench
