# hrc-cell: every target that needs Python runs `setup` first, which creates .venv and
# installs the project (idempotent: it re-installs only when pyproject.toml changed).
PY := .venv/bin/python
STAMP := .venv/.installed
OUT ?= out

.PHONY: setup demo test lint bench bench-smoke soak paper spread docs docs-build clean

setup: $(STAMP)

$(STAMP): pyproject.toml scripts/setup.sh
	bash scripts/setup.sh

demo: setup
	$(PY) -m runtime.cli demo --out $(OUT)/demo

test: setup
	$(PY) -m ruff check .
	$(PY) -m pytest -q
	$(MAKE) docs-build

# the documentation site (docs/, mkdocs.yml): the reference pages generated from the code first
docs-build: setup
	$(PY) docs/gen_reference.py
	NO_MKDOCS_2_WARNING=1 $(PY) -m mkdocs build --strict

docs: setup
	$(PY) docs/gen_reference.py
	NO_MKDOCS_2_WARNING=1 $(PY) -m mkdocs serve --dev-addr 127.0.0.1:8000

lint: setup
	$(PY) -m ruff check .

# Every bench/*.py on its default setting (hours: not in CI). A benchmark accepts --smoke (a tiny
# setting by counts, its real code path, JSON last line) and declares SMOKE_KEYS, the JSON keys
# it promises: tests/bench/test_benchmarks.py runs each with --smoke (`make bench-smoke`).
# A failing benchmark does not stop the others; the target then names each one that failed
# and exits 1.
bench: setup
	@failed=""; for b in bench/*.py; do echo "== $$b"; \
	  $(PY) $$b || { echo "!! $$b failed (exit $$?)"; failed="$$failed $$b"; }; done; \
	if [ -n "$$failed" ]; then echo "make bench: failed:$$failed"; exit 1; fi

bench-smoke: setup
	$(PY) -m pytest -q tests/bench

# the whole cell in real time for 2 hours with faults injected (not in CI; bench/realtime_cell.py)
soak: setup
	$(PY) bench/realtime_cell.py --soak --minutes 120 --out $(OUT)/soak

paper: setup
	$(PY) -m runtime.cli paper --out $(OUT)/paper

# greedy over four data collections and trainings, variants 1 and 2 (the second call reuses the
# data sets and models of the first)
spread: setup
	$(PY) -m runtime.cli spread --out $(OUT)/spread --variant 1
	$(PY) -m runtime.cli spread --out $(OUT)/spread --variant 2 --policies greedy,monte-carlo-fresh,monte-carlo-ops

clean:
	rm -rf $(OUT) .pytest_cache site docs/reference/gen
