# Two commands on a fresh machine with only Python: `make demo` and `make test` (lint, the docs, then the tests).
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# Let Python cache the bytecode of what it imports, even where the environment turns that off (some set
# PYTHONDONTWRITEBYTECODE=1): every process the tests start imports JAX, and compiling it from source each
# time costs about 6 of a fresh process's 12 CPU seconds on a 2-core machine (`python -c "import ombrl.cli, ray"`)
export PYTHONDONTWRITEBYTECODE :=

.PHONY: demo test install clean bench docs

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --no-compile -e ".[test,sweep,docs]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/ombrl demo --out runs/demo

test: $(STAMP)
	$(VENV)/bin/ruff check src tests bench
	$(MAKE) --no-print-directory docs
	$(PY) -m pytest -q -n 3 --dist loadscope --no-loadscope-reorder --durations=25

# the documentation site, built offline into site/; --strict fails on a broken link, a missing page or a warning
docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict  # not --quiet: it hides the warnings --strict counts

clean:
	rm -rf $(VENV) runs site .pytest_cache
