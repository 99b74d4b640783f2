# Two commands on a fresh machine with only Python: `make demo` and `make test` (lint, then the tests).
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# Let Python cache the bytecode of what it imports, even where the environment turns that off (this project's
# machines set PYTHONDONTWRITEBYTECODE=1): every process the tests start imports JAX, and compiling it from
# source each time cost about 6 of a fresh process's 12 CPU seconds here (`python -c "import ombrl.cli, ray"`)
export PYTHONDONTWRITEBYTECODE :=

.PHONY: demo test install clean bench

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --no-compile -e ".[test,sweep]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/ombrl demo --out runs/demo

test: $(STAMP)
	$(VENV)/bin/ruff check src tests bench
	$(PY) -m pytest -q -n 3 --dist worksteal --durations=25

clean:
	rm -rf $(VENV) runs .pytest_cache
