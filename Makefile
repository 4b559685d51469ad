# hrc-cell: every target that needs Python runs `setup` first, which creates .venv and
# installs the project (idempotent: it re-installs only when pyproject.toml changed).
PY := .venv/bin/python
STAMP := .venv/.installed
OUT ?= out

.PHONY: setup demo test lint bench paper clean

setup: $(STAMP)

$(STAMP): pyproject.toml scripts/setup.sh
	bash scripts/setup.sh

demo: setup
	$(PY) -m runtime.cli demo --out $(OUT)/demo

test: setup
	$(PY) -m ruff check .
	$(PY) -m pytest -q

lint: setup
	$(PY) -m ruff check .

bench: setup
	for b in bench/*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

paper: setup
	$(PY) -m runtime.cli paper --out $(OUT)/paper

clean:
	rm -rf $(OUT) .pytest_cache
