# Two entry points for a fresh machine: `make demo` and `make test`.
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.h2a-installed
SHELL  := /bin/bash

.PHONY: setup demo test test-fast bench models clean

$(STAMP): pyproject.toml
	@# open3d links against libusb; install it when missing (needs root, as on the project's machines).
	@if ! ldconfig -p | grep -q libusb-1.0.so.0; then \
	  echo "installing libusb-1.0-0 (open3d needs it)"; \
	  (apt-get update -qq && apt-get install -y -qq libusb-1.0-0) >/dev/null || \
	  { echo "error: could not install libusb-1.0-0; install it by hand (apt-get install libusb-1.0-0)"; exit 1; }; \
	fi
	@test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	@# The CPU build of torch first: a looser spec would pull a multi-GB CUDA build.
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e ".[dev,ray]"
	$(VENV)/bin/h2a models prepare
	touch $(STAMP)

setup: $(STAMP)

demo: setup
	$(VENV)/bin/h2a demo

test: setup
	$(PY) -m pytest -q -n 2 tests

test-fast: setup
	$(PY) -m pytest -q -n 2 -m "not slow" tests

bench: setup
	$(PY) -m benchmarks.run_all

models: setup
	$(VENV)/bin/h2a models prepare --force

clean:
	rm -rf models/generated
