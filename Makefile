# shoal — quick start: `make demo`, `make test`.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test lint unit bench clean venv

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)

# The paper's three-AUV example, in process, then its metrics and figures.
demo: $(STAMP)
	$(VENV)/bin/shoal sim scenarios/paper.toml --out runs/paper.mcap
	$(VENV)/bin/shoal analyze runs/paper.mcap --plots runs/paper-plots

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q tests/unit/test_layering.py

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q

bench: $(STAMP)
	$(PY) bench/bench_sim.py

clean:
	rm -rf $(VENV) runs .pytest_cache .ruff_cache *.egg-info
