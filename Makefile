# The two quick-start commands: `make example` and `make test`. Both build .venv on first use.
VENV ?= .venv
PYTHON ?= python3
BIN := $(VENV)/bin

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e ".[test]"
	touch $@

.PHONY: example test lint
example: $(BIN)/.installed
	$(BIN)/spinefuse simulate session --out examples/out/example.mcap --bmi 24 --frame-size 256x192 --seed 1
	$(BIN)/spinefuse validate examples/out/example.mcap
	$(BIN)/spinefuse inspect examples/out/example.mcap

lint: $(BIN)/.installed
	$(BIN)/ruff check .
	$(BIN)/mypy

test: lint
	$(BIN)/pytest
