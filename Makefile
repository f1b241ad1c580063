# Every target sets itself up from nothing: the virtual environment is created on first use.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
BENCH_STAMP := $(VENV)/.installed-bench

.PHONY: test lint format bench reproduce clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install --quiet -e ".[test]"
	touch $(STAMP)

# Two worker processes (pytest-xdist) by default, one test file each at a time, so that a file's module
# fixtures are built once; TEST_WORKERS=0 runs in this process.
TEST_WORKERS ?= 2
test: $(STAMP)
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: $(STAMP)
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

$(BENCH_STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install --quiet -e ".[test,bench]"
	touch $(BENCH_STAMP)

bench: $(BENCH_STAMP)
	$(PY) benchmarks/bench_ellipsoid.py
	$(PY) benchmarks/bench_ukf.py
	$(PY) benchmarks/bench_sim.py
	$(PY) benchmarks/bench_montecarlo.py

# The paper's table 1 as a Monte Carlo over simulated walks: outputs/paper/ (table.md, results.csv, figures).
reproduce: $(STAMP)
	$(PY) experiments/run.py $(ARGS)

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info
