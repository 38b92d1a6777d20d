# Two-command quick start: `make reproduce` runs the main job, `make test` runs the tests.
# Both bootstrap .venv from pyproject.toml on first use; nothing else needs installing.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: venv reproduce test lint bench clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	$(BIN)/pip install --quiet --no-deps mavproxy==1.8.75
	touch $(STAMP)

venv: $(STAMP)

reproduce: $(STAMP)
	$(BIN)/qdelay-sitl reproduce --out results

test: $(STAMP)
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_core.py

clean:
	rm -rf $(VENV) results .pytest_cache
