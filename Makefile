# Two commands for a fresh machine:
#   make demo   # builds .venv, installs everything, runs the main job: the default leaderboard
#   make test   # builds .venv, installs everything, runs ruff and the test suite
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
CLI := $(VENV)/bin/auv-formation
STAMP := $(VENV)/.installed
# the second gymnasium line: the core suite (no ray, no client libraries) under the newest gymnasium 1.x,
# since ray[rllib] pins gymnasium 1.2.2 in the dev venv (docs/reliability.md)
GYM_LINE ?= gymnasium==1.4.0
VENV_GYM ?= .venv-gym
PY_GYM := $(VENV_GYM)/bin/python
STAMP_GYM := $(VENV_GYM)/.installed
CORE_SUITE := --ignore=tests/test_ray.py --ignore=tests/test_clients.py

.PHONY: demo test lint benchmark reproduce leaderboard-quick clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	# benchmarl declares torchvision, and the only build for torch 2.13 is a CUDA one that cannot load beside
	# the CPU torch ("operator torchvision::nms does not exist"); nothing needs it (docs/marl.md), so it goes
	$(PY) -m pip uninstall -y -q torchvision
	touch $(STAMP)

$(STAMP_GYM): pyproject.toml
	$(PYTHON) -m venv $(VENV_GYM)
	$(PY_GYM) -m pip install -q --upgrade pip
	$(PY_GYM) -m pip install -q -e '.[test-core]' '$(GYM_LINE)'
	touch $(STAMP_GYM)

demo: $(STAMP)
	$(CLI) leaderboard

test: $(STAMP) $(STAMP_GYM)
	$(VENV)/bin/ruff check .
	$(PY) -m auv_formation_env.warmup
	$(PY) -m pytest -q -n 2
	$(PY_GYM) -c "import gymnasium, sys; print('core suite under gymnasium', gymnasium.__version__, file=sys.stderr)"
	$(PY_GYM) -m pytest -q -n 2 $(CORE_SUITE)

leaderboard-quick: $(STAMP)
	$(CLI) leaderboard --quick

benchmark: $(STAMP)
	$(CLI) benchmark

reproduce: $(STAMP)
	$(CLI) reproduce

clean:
	rm -rf $(VENV) $(VENV_GYM) build *.egg-info
