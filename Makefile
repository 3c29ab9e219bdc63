# sumo-bev: every user-facing job goes through here. `make help` lists them.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
SCENARIO ?= intersection5
VEHICLES ?= 100

.PHONY: help setup nets test demo bench clean

help:
	@echo "make setup   - create $(VENV) and install sumo-bev with SUMO, torch and test tools"
	@echo "make test    - set up if needed, then run the test suite (real SUMO)"
	@echo "make demo    - set up if needed, then record a short episode under runs/demo/"
	@echo "make bench   - set up if needed, then print the speed benchmark as JSON"
	@echo "make nets    - build (netconvert) and check the shipped scenarios"

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	$(MAKE) --no-print-directory nets
	touch $(STAMP)

setup: $(STAMP)

nets:
	$(PY) -m sumo_bev.scenario build roundabout
	$(PY) -m sumo_bev.scenario build intersection5
	$(PY) -m sumo_bev.scenario build intersection4

test: $(STAMP)
	$(PY) -m pytest -q tests

demo: $(STAMP)
	$(PY) -m sumo_bev.demo --scenario $(SCENARIO) --vehicles $(VEHICLES) --out runs/demo

bench: $(STAMP)
	$(PY) -m sumo_bev.bench --json

clean:
	rm -rf runs/demo .pytest_cache
