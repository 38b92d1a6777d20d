# Two-command quick start: `make reproduce` runs the main job, `make test` runs the tests.
# Both bootstrap .venv from pyproject.toml on first use; nothing else needs installing.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: venv reproduce test lint bench clean docker-images

$(STAMP): pyproject.toml docker/constraints.txt
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]' --constraint docker/constraints.txt
	$(BIN)/pip install --quiet --no-deps mavproxy==1.8.75
	$(BIN)/python -m qdelay_sitl.sim.warmup  # compile run's and reproduce's kernels into numba's cache now
	touch $(STAMP)

venv: $(STAMP)

reproduce: $(STAMP)
	$(BIN)/qdelay-sitl reproduce --out results

test: $(STAMP)
	$(BIN)/python -m pytest -q

# The live compose test's prerequisites (tests/test_docker_live.py): Debian's docker.io and debootstrap,
# the offline base and router images (docker/offline/, cached). Root only; elsewhere it says why and the
# test skips. CI (.ci/run) runs it before `make test`.
docker-images:
	docker/offline/provision.sh

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_core.py

clean:
	rm -rf $(VENV) results .pytest_cache
