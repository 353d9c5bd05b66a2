# imogic_jax needs Python 3.12 (jax >= 0.11; see README). The first `make train` or `make test`
# creates .venv with it and installs the project with its test tools.
PYTHON312 := $(shell for p in python3.12 $$(ls -d $$HOME/.pyenv/versions/3.12*/bin/python3.12 /usr/local/bin/python3.12 /usr/bin/python3.12 2>/dev/null); do \
  $$p -c 'import sys; sys.exit(sys.version_info[:2] != (3, 12))' 2>/dev/null && echo $$p && break; done)
VENV := .venv
PY := $(VENV)/bin/python

.PHONY: train test lint
$(VENV)/.installed: pyproject.toml
	@if [ -z "$(PYTHON312)" ]; then \
	  echo "imogic_jax needs Python 3.12 and none was found (tried python3.12 and ~/.pyenv/versions/3.12*)." >&2; \
	  echo "Install it (for example 'pyenv install 3.12' or 'apt-get install python3.12-venv') and run make again." >&2; \
	  exit 1; fi
	$(PYTHON312) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	touch $@

train: $(VENV)/.installed
	$(PY) -m experiments.train $(ARGS)

test: $(VENV)/.installed
	$(PY) -m pytest -q -n 2 -m 'not realtime' $(ARGS)
	@# The real-time tests time a 100 Hz loop against a robot process on a shared 2-core machine, where
	@# the scheduler now and then pauses a process for tens of ms: a failed one runs once more (pytest
	@# reports the rerun), so one pause does not fail the suite; a test that fails twice does. They are
	@# collected from tests/executor alone: collecting the whole suite imports JAX, MJX, Brax and Ray
	@# into the process whose loop they time, which made the peg's 100 Hz run miss states.
	$(PY) -m pytest -q -m realtime --reruns 1 $(or $(ARGS),tests/executor) || [ $$? -eq 5 ]  # 5: ARGS selected no real-time test

lint: $(VENV)/.installed
	$(PY) -m ruff check imogic_jax experiments benchmarks tests
	$(PY) -m mypy
