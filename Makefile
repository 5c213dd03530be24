# The two quick-start commands: `make example` and `make test`. Both build .venv on first use.
VENV ?= .venv
PYTHON ?= python3
BIN := $(VENV)/bin

# constraints.txt pins every package (the lint, type-check and test tools above all) to the versions tested.
$(BIN)/.installed: pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet -c constraints.txt --upgrade pip
	$(BIN)/pip install --quiet -c constraints.txt -e ".[test]"
	touch $@

# Empty: analyze uses the first bundle of $SPINEFUSE_MODELS, ~/.cache/spinefuse/models and the bundle shipped
# inside the package (spinefuse/models/default_bundle). `make example MODELS=DIR` uses DIR instead.
MODELS ?=

.PHONY: example models test lint
# The main job: simulate a session and analyse it with the shipped models (no training).
example: $(BIN)/.installed
	$(BIN)/spinefuse simulate session --out examples/out/example.mcap --bmi 24 --frame-size 256x192 --seed 1
	$(BIN)/spinefuse validate examples/out/example.mcap
	$(BIN)/spinefuse analyze examples/out/example.mcap $(if $(MODELS),--models $(MODELS)) --out examples/out/example-report

# Retrain the default bundle with the project's recipe (minutes on a CPU) into examples/out/models.
models: $(BIN)/.installed
	$(BIN)/spinefuse train default --out examples/out/models

lint: $(BIN)/.installed
	$(BIN)/ruff check .
	$(BIN)/mypy

test: lint
	$(BIN)/pytest
