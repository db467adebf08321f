# The README's two commands: `make demo` (main job on embedded defaults) and `make test`.
# Both set up the machine first (scripts/setup.sh is idempotent).
VENV ?= .venv
PY := $(VENV)/bin/python

.PHONY: setup demo test test-integration test-e2e test-all bench format clean

setup:
	@bash scripts/setup.sh

demo: setup
	$(VENV)/bin/mi-msdi generate "walk four meters toward a table two meters away" --out out/demo --overwrite --render-every 2

# Tests in tiers (pyproject.toml's markers): `make test` the unit tests (what CI runs), then the
# integration and end-to-end tiers; `make test-all` every tier, slow checks included.
PYTEST := $(PY) -m pytest -q --durations=10

test: setup
	$(PYTEST) -m "not integration and not e2e and not slow"

test-integration: setup
	$(PYTEST) -m integration

test-e2e: setup
	$(PYTEST) -m e2e

test-all: setup
	$(PYTEST)

# the layout and the lint of pyproject.toml's [tool.ruff] (tests/test_lint.py checks both)
LINTED := mi_msdi tests bench scripts notebooks/make_notebooks.py

format: setup
	$(VENV)/bin/ruff format $(LINTED)
	$(VENV)/bin/ruff check $(LINTED)

bench: setup
	$(PY) bench/render.py

clean:
	rm -rf out .pytest_cache
