# The two set-up commands of README: `make demo` and `make test`. Each creates .venv and
# installs the package with its extras from pyproject.toml, so a fresh machine needs
# nothing but Python 3.11 with venv.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
PYTEST_WORKERS ?= 2
# many tiny matrix products: multi-threaded OpenBLAS only oversubscribes the 2 cores
export OPENBLAS_NUM_THREADS ?= 1

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev]'
	touch $(STAMP)

.PHONY: install demo test lint bench fuzz wheel-smoke
install: $(STAMP)

demo: $(STAMP)
	$(BIN)/cellsvc demo --out demo-out

test: $(STAMP)
	$(BIN)/ruff check cellsvc postprocessors tests bench
	$(BIN)/python -m pytest -n $(PYTEST_WORKERS) -q

lint: $(STAMP)
	$(BIN)/ruff check cellsvc postprocessors tests bench

bench: $(STAMP)
	bench/run

# schemathesis, every operation, --checks all, bounded examples (README "API fuzzing").
# `make fuzz` runs on SQLite (seed 1); `make fuzz-pg` on a scratch database of the
# PostgreSQL server FUZZ_PG_URL with a second seed (CI's scheduled run: README).
FUZZ_EXAMPLES ?= 50
FUZZ_SEED ?= 1
FUZZ_PG_SEED ?= 2
FUZZ_PG_URL ?= $(or $(CELLSVC_TEST_PG_URL),postgresql+psycopg://postgres@127.0.0.1:5432/test)
.PHONY: fuzz-pg
fuzz: $(STAMP)
	$(BIN)/python tests/service/fuzz_api.py --max-examples $(FUZZ_EXAMPLES) --seed $(FUZZ_SEED) $(FUZZ_ARGS)

fuzz-pg: $(STAMP)
	$(BIN)/python tests/service/fuzz_api.py --max-examples $(FUZZ_EXAMPLES) --seed $(FUZZ_PG_SEED) --pg $(FUZZ_PG_URL) $(FUZZ_ARGS)

# The wheel in a fresh venv: cellsvc db upgrade && cellsvc demo (deploy/wheel-smoke.sh).
wheel-smoke: $(STAMP)
	DEV_VENV=$(CURDIR)/$(VENV) deploy/wheel-smoke.sh
