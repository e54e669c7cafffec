# Two commands set up a fresh machine and run the project:
#   make demo   create .venv if missing, install jaxmpc with pinned dependencies, run `jaxmpc walk`
#   make test   the same set-up, then the test suite (with TSID itself as a reference, from .venv-tsid)
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
TSID_VENV := .venv-tsid
TSID_STAMP := $(TSID_VENV)/.installed
# Every jaxmpc command keeps JAX's compiled programs in the user's cache folder
# (~/.cache/jaxmpc/jax; JAXMPC_CACHE=off turns it off), so a second `make demo` skips XLA's compilation.

.PHONY: setup demo test bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

$(TSID_STAMP): requirements-tsid.txt
	test -x $(TSID_VENV)/bin/python || $(PYTHON) -m venv $(TSID_VENV)
	$(TSID_VENV)/bin/python -m pip install --quiet -r requirements-tsid.txt
	touch $(TSID_STAMP)

setup: $(STAMP)

demo: setup
	$(BIN)/jaxmpc walk

# Two pytest workers, each test file on one of them (its module fixtures compile once): the suite is
# mostly XLA compiling on one thread, so two workers use both of CI's cores (33 min instead of 53, 2026-12-17;
# the workers and the commands they start held up to 18.6 GB together).
test: setup $(TSID_STAMP)
	JAXMPC_TSID_PYTHON=$(CURDIR)/$(TSID_VENV)/bin/python $(BIN)/pytest -v --durations=30 -n 2 --dist loadfile

clean:
	rm -rf $(VENV) $(TSID_VENV) .pytest_cache
