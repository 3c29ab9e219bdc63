# sumo-bev: every user-facing job goes through here. `make help` lists them.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
SCENARIO ?= intersection5
VEHICLES ?= 100
FRAMES   ?= 20000
WORKERS  ?= 2
EXECUTOR ?= local
RAY_ADDRESS ?=
DATA     ?= data/bev
HEADS    ?= rec,plan,pred
PROFILE  ?= cpu
METHOD   ?= ours
CONTROL  ?=
SEED     ?= 0
STEPS    ?=
RL_CONFIG ?= training/configs/cpu_speed.yaml
VAE_DIR  ?=
DEVICE   ?= auto
AGGRESSIVE ?= $(if $(filter intersection5 intersection4,$(SCENARIO)),0.5,0.2)
EPISODES ?= 100
RUNS     ?= 3
ROOT     ?= runs/$(PROFILE)
JOBS     ?=
comma := ,
# the executor switch of every long job: local (default, no Ray) or ray (on the cluster at RAY_ADDRESS, else Ray here)
EXEC_FLAGS = --executor $(EXECUTOR) $(if $(RAY_ADDRESS),--ray-address $(RAY_ADDRESS))
HEADS_NAME = $(subst $(comma),_,$(HEADS))
# trained here (runs/rl) if any, else the agents shipped under models/
POLICIES = $(or $(wildcard runs/rl/$(SCENARIO)/$(METHOD)/seed*/policy.pt),$(wildcard models/$(SCENARIO)/$(METHOD)/seed*/policy.pt))
GEN_POLICIES = $(or $(wildcard runs/rl/intersection5/$(METHOD)/seed*/policy.pt),$(wildcard models/intersection5/$(METHOD)/seed*/policy.pt))

.PHONY: help setup nets test demo demo-env bench docs clean dataset train-vae train-rl evaluate generalise curves reproduce

help:
	@echo "make setup   - create $(VENV) and install sumo-bev with SUMO, torch, test tools, ray, stable-baselines3 and mkdocs"
	@echo "make test    - set up if needed, then run the test suite (real SUMO)"
	@echo "make demo    - set up if needed, then record a short episode under runs/demo/"
	@echo "make bench   - set up if needed, then print the speed benchmark as JSON"
	@echo "make docs    - set up if needed, then build the documentation site into site/ (strict)"
	@echo "make nets    - build (netconvert) and check the shipped scenarios"
	@echo "make dataset [FRAMES=20000 WORKERS=2]  - BEV dataset under $(DATA)"
	@echo "make train-vae [HEADS=rec,plan,pred PROFILE=cpu|paper]    - multi-head VAE under runs/vae/<heads>"
	@echo "make train-rl SCENARIO=intersection5 [METHOD=ours CONTROL=speed|full|accel (default: the config's, accel for a continuous method) SEED=0 STEPS=45000 VAE_DIR=runs/vae RL_CONFIG=...]; no VAE under runs/vae: the shipped models/vae"
	@echo "make evaluate SCENARIO=... METHOD=... [RUNS=3 EPISODES=100]  - paper tables under runs/eval/ (runs/rl agents, else models/)"
	@echo "make generalise [METHOD=...]  - intersection5 agents on intersection4 (paper Table IV)"
	@echo "make curves   - learning curves of every run under runs/rl"
	@echo "make reproduce [PROFILE=cpu|paper ROOT=runs/PROFILE JOBS=]  - the paper's experiments end to end, resumable"
	@echo "  PROFILE=budget: the budget study (ours, dqn_rec, ours_aff at 45 k / 90 k / 180 k decisions; runs/budget/budget.md)"
	@echo "  dataset, train-rl, evaluate, generalise and reproduce take EXECUTOR=local|ray [RAY_ADDRESS=host:port]:"
	@echo "  local (default) runs here without Ray; ray runs on the cluster at RAY_ADDRESS, else on a Ray started here"

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,ray,sb3,docs]'
	$(MAKE) --no-print-directory nets
	touch $(STAMP)

setup: $(STAMP)

nets:
	$(PY) -m sumo_bev.scenario build roundabout
	$(PY) -m sumo_bev.scenario build intersection5
	$(PY) -m sumo_bev.scenario build intersection4

test: $(STAMP)
	$(PY) -m pytest -q tests --durations=15

SHIPPED = models/intersection5/ours_aff/seed0/policy.pt

demo: $(STAMP)
	$(PY) -m sumo_bev.demo --scenario $(SCENARIO) --vehicles $(VEHICLES) --out runs/demo
	$(PY) -m evaluation.pipeline --profile demo --root runs/demo/pipeline --device $(DEVICE)
	@if [ -f $(SHIPPED) ]; then \
	  $(PY) -m evaluation.evaluate --policy $(SHIPPED) --references none --scenario intersection5 --vehicles 100 \
	    --aggressive 0.5 --runs 1 --episodes 2 --record 2 --no-progress --out runs/demo/shipped_agent > /dev/null && \
	  echo "shipped agent (models/): runs/demo/shipped_agent/gifs/ and tables.md"; fi

demo-env: $(STAMP)
	$(PY) -m sumo_bev.demo --scenario $(SCENARIO) --vehicles $(VEHICLES) --out runs/demo

dataset: $(STAMP)
	$(PY) -m sumo_bev.dataset build $(DATA) --frames $(FRAMES) --workers $(WORKERS) $(EXEC_FLAGS)
	$(PY) -m sumo_bev.dataset inspect $(DATA)

train-vae: $(STAMP)
	$(PY) -m training.vae --data $(DATA) --heads $(HEADS) --profile $(PROFILE) --device $(DEVICE) --out runs/vae/$(HEADS_NAME)

train-rl: $(STAMP)
	$(PY) -m training.train --config $(RL_CONFIG) --scenario $(SCENARIO) --method $(METHOD) $(if $(CONTROL),--control $(CONTROL)) \
	    --seed $(SEED) $(if $(STEPS),--steps $(STEPS)) --device $(DEVICE) --aggressive $(AGGRESSIVE) $(if $(VAE_DIR),--vae-dir $(VAE_DIR)) \
	    --out runs/rl/$(SCENARIO)/$(METHOD)/seed$(SEED) $(EXEC_FLAGS)

evaluate: $(STAMP)
	$(PY) -m evaluation.evaluate $(addprefix --policy ,$(POLICIES)) --scenario $(SCENARIO) \
	    --aggressive $(AGGRESSIVE) --runs $(RUNS) --episodes $(EPISODES) --device $(DEVICE) --out runs/eval/$(SCENARIO) \
	    $(EXEC_FLAGS)

generalise: $(STAMP)
	$(PY) -m evaluation.generalise $(addprefix --policy ,$(GEN_POLICIES)) \
	    --aggressive $(AGGRESSIVE) --runs $(RUNS) --episodes $(EPISODES) --device $(DEVICE) \
	    --out runs/eval/generalise $(EXEC_FLAGS)

curves: $(STAMP)
	$(PY) -m evaluation.curves --runs runs/rl --out runs/eval/curves.png

reproduce: $(STAMP)
	$(PY) -m evaluation.pipeline --profile $(PROFILE) --root $(ROOT) --device $(DEVICE) $(if $(JOBS),--jobs $(JOBS)) \
	    $(EXEC_FLAGS)

bench: $(STAMP)
	$(PY) -m benchmarks --json

docs: $(STAMP)
	$(PY) -m mkdocs build --strict -d site

clean:
	rm -rf runs/demo .pytest_cache
