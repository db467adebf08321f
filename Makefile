# The README's two commands: `make demo` (main job on embedded defaults) and `make test`.
# Both set up the machine first (scripts/setup.sh is idempotent).
VENV ?= .venv
PY := $(VENV)/bin/python

.PHONY: setup demo test test-all bench clean

setup:
	@bash scripts/setup.sh

demo: setup
	$(VENV)/bin/mi-msdi generate "walk four meters toward a table two meters away" --out out/demo --overwrite --render-every 2

test: setup
	$(PY) -m pytest -m "not slow" -q

test-all: setup
	$(PY) -m pytest -q

bench: setup
	$(PY) bench/render.py

clean:
	rm -rf out .pytest_cache
