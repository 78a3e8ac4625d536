# Two commands for a fresh machine:
#   make demo   # builds .venv, installs everything, runs the main job: the default leaderboard
#   make test   # builds .venv, installs everything, runs ruff and the test suite
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
CLI := $(VENV)/bin/auv-formation
STAMP := $(VENV)/.installed

.PHONY: demo test lint benchmark reproduce leaderboard-quick clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(CLI) leaderboard

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -m auv_formation_env.core.warmup
	$(PY) -m pytest -q -n 2

leaderboard-quick: $(STAMP)
	$(CLI) leaderboard --quick

benchmark: $(STAMP)
	$(CLI) benchmark

reproduce: $(STAMP)
	$(CLI) reproduce

clean:
	rm -rf $(VENV) build *.egg-info
