# CBC: the two commands are `make demo` and `make test` (both set up what is missing).
SHELL := /bin/bash
PYTHON ?= python3.11
ENV := source $(CURDIR)/env.sh

.PHONY: setup demo test lint clean-build help

help:
	@echo "make demo   set up if needed, then run the main job on the embedded default"
	@echo "make test   set up if needed, then run every test"
	@echo "make setup  create .venv, install pinned packages, build cbc_ws (idempotent)"
	@echo "make lint   pyflakes over the packages, tests and tools (make test runs it too)"

setup:
	@command -v $(PYTHON) >/dev/null 2>&1 && $(PYTHON) -c 'import sys' >/dev/null 2>&1 || { \
	  echo "setup failed at step 1/5 (python): interpreter '$(PYTHON)' not found or not runnable." >&2; \
	  echo "What to do: install CPython 3.11 or point PYTHON at it, e.g. PYTHON=python3.11 make setup. Nothing was changed." >&2; \
	  exit 2; }
	@$(PYTHON) tools/setup_env.py

# pytest exit code 5 means "no tests collected": that must fail, not pass silently.
test: setup
	@$(ENV) && python -m pytest $(PYTEST_ARGS); rc=$$?; \
	  if [ $$rc -eq 5 ]; then echo "make test: pytest collected no tests (exit 5); failing" >&2; exit 1; fi; \
	  exit $$rc

# The pyflakes check of `make test` alone (its paths live in that test, in one place).
lint: setup
	@$(ENV) && python -m pytest -q tests/test_foundation.py::test_sources_pass_pyflakes

demo: setup
	@$(ENV) && cbc demo

clean-build:
	rm -rf cbc_ws/build cbc_ws/install cbc_ws/log .venv/.cbc_setup/workspace
