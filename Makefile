# dexfactory: `make demo` runs the main job on the embedded default; `make test` runs the test suite.
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# The robot models from the team's local copy where there is one (offline machines; a folder docker created
# for its mount is empty); elsewhere the Menagerie loader downloads them.
ifneq ($(wildcard $(abspath ../shared/menagerie)/*),)
export MENAGERIE_ROOT ?= $(abspath ../shared/menagerie)
endif
export PIP_DISABLE_PIP_VERSION_CHECK := 1

.PHONY: demo test test-faults lint pictures bench-sim clean

$(STAMP): pyproject.toml sdk/pyproject.toml
	@command -v python3.11 >/dev/null || { echo "dexfactory needs Python 3.11"; exit 1; }
	@bash deploy/system-packages.sh
	python3.11 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# torch first and exactly: the CPU build of this release is on local disk (other specs pull CUDA builds).
	$(PY) -m pip install -q torch==2.13.0
	# The SDK is its own light package (httpx, pydantic); "./sdk", as a bare "sdk" reads as an index name.
	$(PY) -m pip install -q -e ./sdk
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/dexfactory demo $(ARGS)

pictures: $(STAMP)
	$(VENV)/bin/dexfactory pictures $(ARGS)

lint: $(STAMP)
	$(VENV)/bin/ruff check shared services sdk bench tests
	$(VENV)/bin/ruff format --check shared services sdk bench tests
	$(VENV)/bin/mypy
	$(VENV)/bin/lint-imports

test: $(STAMP) lint
	$(VENV)/bin/pytest -q $(ARGS)

# The stack through crashes and outages (tests/services/test_faults.py; several minutes): not in `make test`.
test-faults: $(STAMP)
	$(VENV)/bin/pytest -q -m faults tests/services/test_faults.py

bench-sim: $(STAMP)
	$(PY) bench/sim.py $(ARGS)

clean:
	rm -rf $(VENV) .venv-peer .mypy_cache .ruff_cache .pytest_cache

# The factory as local processes (Redis, S3 via SeaweedFS, the API on 127.0.0.1:8000, WORKERS sim workers,
# an rl and a bc worker); `make down` stops exactly what `make up` started (pid files under .dexfactory/).
.PHONY: up down openapi
WORKERS ?= 2

up: $(STAMP)
	$(PY) -m services.local_stack up --workers $(WORKERS)

down:
	$(PY) -m services.local_stack down

openapi: $(STAMP)
	$(PY) -m services.api.export_openapi
	$(PY) sdk/tools/generate_models.py

.PHONY: compose-smoke
# compose.yaml run for real (as root): its own dockerd, a debootstrapped base image, 3 sim workers, one job, a
# full teardown. Not part of `make test`; images are cached in DEXFACTORY_SMOKE_CACHE
# (default /var/cache/dexfactory-compose-smoke).
compose-smoke: $(STAMP)
	bash deploy/compose_smoke.sh
