# Two commands set everything up on a fresh machine: `make run` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
CHROMIUM ?= /usr/bin/chromium
FLEXRL_DATA ?= ./flexrl-data
# Test processes: each test file runs whole on one worker (its module fixtures are built
# once). Three on two cores: the tests are single-threaded (OMP_NUM_THREADS=1) but wait a
# quarter of their time (browsers, servers, Ray, subprocesses), so a third worker fills
# the idle core-time. Measured on a 2-core AVX2 EPYC beside a niced study: 2 workers
# 14:25 for 673 tests at 65% CPU use, 3 workers 12:01 for 761 tests at 73%.
TEST_WORKERS ?= 3

.PHONY: install run test test-fast coverage lint format chromium bench wheel-check clean

EXAMPLE := examples/flexrl-example-task
# The venv is rebuilt when pyproject.toml, the tested pins or the example plugin change.
# The example task plugin (README "Your own task") is installed as a user would install
# theirs, so that the suite finds it through its entry point and trains it.
$(STAMP): pyproject.toml constraints.txt $(EXAMPLE)/pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e '.[dev]'
	$(PY) -m pip install -q -c constraints.txt -e $(EXAMPLE)
	touch $(STAMP)

install: $(STAMP)

# Debian's chromium for the browser tests (playwright cannot download browsers here).
chromium:
	@if [ ! -x $(CHROMIUM) ]; then \
	  echo "installing Debian's chromium"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium; \
	fi

run: install
	$(VENV)/bin/flexrl serve --data $(FLEXRL_DATA)

test: install chromium
	$(PY) -m pytest -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder --durations=25

# The same suite with line coverage of the library and the backend (a little slower).
coverage: install chromium
	$(PY) -m pytest -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder \
	  --cov=flexrl_core --cov=app --cov-report=term:skip-covered

test-fast: install
	$(PY) -m pytest -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder -m "not slow"

lint: install
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/lint-imports
	$(VENV)/bin/mypy

format: install
	$(VENV)/bin/ruff check --fix .
	$(VENV)/bin/ruff format .

# The wheel, installed non-editable into a fresh venv, serves the page and the docs
# (issue 12.3); ~1-2 min with pip's cache.
wheel-check: install
	PYTHON=$(PY) bash .ci/wheel-check

# Speed measurements (not tests); installs the `bench` extra (Stable-Baselines3, the peer).
bench: install
	$(PY) -m pip install -q -c constraints.txt -e '.[dev,bench]'
	$(PY) benchmarks/tasks_stepping.py
	$(PY) benchmarks/throughput.py
	$(PY) benchmarks/surface_redraw.py

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info
