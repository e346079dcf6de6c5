# The two commands of the README: `make demo` and `make test`. Everything else is their set-up.
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
PYTHON ?= $(shell command -v python3.11 || command -v python3)
DEMO ?= out/demo

.PHONY: setup dev demo test bench lint clean

# Open3D's wheel links against libusb-1.0; install it when missing (root), else say how.
$(VENV)/.system-deps:
	@if ! ldconfig -p | grep -q 'libusb-1.0.so.0'; then \
	  if [ "$$(id -u)" = 0 ]; then \
	    echo "installing libusb-1.0 (needed by open3d)"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0; \
	  else \
	    echo "open3d needs libusb-1.0; run: sudo apt-get install -y libusb-1.0-0" >&2; exit 1; \
	  fi; \
	fi
	@mkdir -p $(VENV) && touch $@

$(VENV)/bin/python:
	@$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 11), "semfuse needs Python >= 3.11"'
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip

$(VENV)/.installed: pyproject.toml | $(VENV)/bin/python
	$(PY) -m pip install -q -e .
	@touch $@

$(VENV)/.installed-dev: pyproject.toml | $(VENV)/bin/python
	$(PY) -m pip install -q -e ".[dev]"
	@touch $@ $(VENV)/.installed

setup: $(VENV)/.system-deps $(VENV)/.installed
dev: $(VENV)/.system-deps $(VENV)/.installed-dev

# The embedded default, end to end: simulate an office mapping run and a flight, build the
# semantic map, localize the flight (fused), evaluate it; results and run.rrd in $(DEMO)/results.
demo: setup
	rm -rf $(DEMO)
	$(VENV)/bin/semfuse simulate office -o $(DEMO)/office_mapping --trajectory mapping --duration 60 --fps 10 --seed 1
	$(VENV)/bin/semfuse simulate office -o $(DEMO)/office_flight --trajectory flight --duration 20 --seed 2
	$(VENV)/bin/semfuse info $(DEMO)/office_flight
	$(VENV)/bin/semfuse map $(DEMO)/office_mapping -o $(DEMO)/office_map.npz
	$(VENV)/bin/semfuse run $(DEMO)/office_flight --map $(DEMO)/office_map.npz -o $(DEMO)/results
	$(VENV)/bin/semfuse eval $(DEMO)/office_flight/groundtruth.txt $(DEMO)/results/latest/trajectory.txt
	@echo "open the recording with: rerun $(DEMO)/results/latest/run.rrd"

test: dev
	$(VENV)/bin/python -m pytest -q

lint: dev
	$(VENV)/bin/ruff check . && $(VENV)/bin/ruff format --check .

# The benchmark suite: bench/results.md, bench/results.json and plots (QUICK=1: one seed, short flights).
bench: setup
	$(VENV)/bin/semfuse bench -o bench $(if $(QUICK),--quick)

clean:
	rm -rf $(VENV) out results .pytest_cache
