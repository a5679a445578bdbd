# The two set-up-and-go commands of the README. Each builds .venv on first use.
PY ?= python3.11
VENV := .venv
STAMP := $(VENV)/.installed

.PHONY: run test lint

$(STAMP): pyproject.toml
	test -x $(VENV)/bin/python || $(PY) -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --upgrade pip
	# torch first and exact: the CPU wheel on disk; nothing else may choose it.
	$(VENV)/bin/pip install --quiet torch==2.13.0
	$(VENV)/bin/pip install --quiet -e '.[dev]'
	# The shipped models into the project's MLflow registry (~/.dldrl), so that
	# `dldrl solve --model models:/dldrl-u4-n80@champion` resolves right away.
	$(VENV)/bin/dldrl register --shipped
	touch $(STAMP)

run: $(STAMP)
	$(VENV)/bin/dldrl demo

# pytest exits 5 when it collects no tests: a failure for the main pass (an empty
# collection must never show green), accepted only for the exclusive pass. Two workers
# (pytest-xdist, whole files per worker so that module fixtures start once) fill the
# two cores that single-threaded tests and Ray start-ups leave half idle; the tests
# marked `exclusive` stop every Ray on the machine, so they run alone afterwards.
# The slowest tests are listed so that CI's time (kept under 20 minutes) has its
# culprits named.
PYTEST := $(VENV)/bin/python -m pytest -q
test: $(STAMP)
	rc1=0; $(PYTEST) -n 2 --dist loadfile -m "not exclusive" --durations=15 || rc1=$$?; \
	rc2=0; $(PYTEST) -m exclusive --durations=3 || rc2=$$?; \
	if [ $$rc1 -ne 0 ]; then exit $$rc1; fi; \
	if [ $$rc2 -ne 0 ] && [ $$rc2 -ne 5 ]; then exit $$rc2; fi

lint: $(STAMP)
	$(VENV)/bin/ruff check . && $(VENV)/bin/mypy models pipeline storage classical workers benchmarks
