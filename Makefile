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

# The paper's three-AUV example as a live fleet (one OS process per vehicle, netem
# and the recorder, over Zenoh on loopback) at 50x real time, then its figures.
demo: $(STAMP)
	$(VENV)/bin/shoal up scenarios/paper.toml --rtf 50 --out runs/paper-live.mcap
	$(VENV)/bin/shoal analyze runs/paper-live.mcap --plots runs/paper-plots --quiet

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q tests/unit/test_layering.py

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q

bench: $(STAMP)
	$(PY) bench/bench_sim.py
	$(PY) bench/bench_channel.py
	$(PY) bench/bench_live.py
	$(PY) bench/bench_view.py

clean:
	rm -rf $(VENV) runs .pytest_cache .ruff_cache *.egg-info
