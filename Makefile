# The two quick-start commands: `make example` and `make test`. Both build .venv on first use.
VENV ?= .venv
PYTHON ?= python3
BIN := $(VENV)/bin

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e ".[test]"
	touch $@

MODELS ?= examples/out/models

.PHONY: example test lint
# The main job: simulate a session, train the default models once (cached in $(MODELS)), analyse the session.
example: $(MODELS)/bundle.json
	$(BIN)/spinefuse simulate session --out examples/out/example.mcap --bmi 24 --frame-size 256x192 --seed 1
	$(BIN)/spinefuse validate examples/out/example.mcap
	$(BIN)/spinefuse analyze examples/out/example.mcap --models $(MODELS) --out examples/out/example-report

$(MODELS)/bundle.json: $(BIN)/.installed
	$(BIN)/spinefuse train default --out $(MODELS)

lint: $(BIN)/.installed
	$(BIN)/ruff check .
	$(BIN)/mypy

test: lint
	$(BIN)/pytest
