# Two set-up commands: `make demo` and `make test`. Both bootstrap .venv from nothing (only Python
# 3.11 needed): the exact versions of requirements.lock first, then oavc itself, editable.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
LOCK := requirements.lock
UV_VERSION := 0.13.8

.PHONY: demo test lint lock bench campaign compare train clean

$(STAMP): pyproject.toml $(LOCK)
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet -r $(LOCK)
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

# Rewrite requirements.lock from pyproject.toml (Python 3.11, Linux x86_64, the dev extra and the
# build backend). Versions already in the lock are kept while they still fit; uv runs from a
# throw-away venv.
lock:
	tmp=$$(mktemp -d) && $(PYTHON) -m venv $$tmp/venv \
	&& $$tmp/venv/bin/python -m pip install --quiet uv==$(UV_VERSION) \
	&& printf 'setuptools>=77\n' | $$tmp/venv/bin/uv pip compile pyproject.toml - --extra dev \
		--python-version 3.11 --python-platform x86_64-unknown-linux-gnu \
		--custom-compile-command "make lock" --quiet -o $(LOCK); \
	status=$$?; rm -rf $$tmp; exit $$status

demo: $(STAMP)
	$(BIN)/oavc run scenarios/paper_moving_target.toml --out out/demo --plots

test: $(STAMP)
	$(BIN)/ruff check oavc controllers tests benchmarks
	$(BIN)/python -m pytest -n 2 -q

lint: $(STAMP)
	$(BIN)/ruff check oavc controllers tests benchmarks
	$(BIN)/ruff format --check oavc controllers tests benchmarks

bench: $(STAMP)
	$(BIN)/python benchmarks/geometry.py
	$(BIN)/python benchmarks/density.py
	$(BIN)/python benchmarks/physics.py
	$(BIN)/python benchmarks/tracking.py
	$(BIN)/python benchmarks/run.py
	$(BIN)/python benchmarks/recording.py
	$(BIN)/python benchmarks/batch.py

# The safety campaign (issue 11): every family of scenarios/campaign/ (11 files) x 91 seeds =
# 1,001 randomized runs of oavc + MPC with the realistic defaults, 8-10 s each; fails on a contact
# or an error. Resumable: the same command completes an interrupted campaign.
campaign: $(STAMP)
	$(BIN)/oavc batch scenarios/campaign/*.toml \
		--seeds 91 --planners oavc --controllers mpc --workers 2 --out out/campaign

# Every registered planner on the moving-target scenario (the baselines do collide: exit 1 is expected).
compare: $(STAMP)
	-$(BIN)/oavc compare scenarios/paper_moving_target.toml --seeds 10 --workers 2

# Train a small policy inside the safe cells (issue 16; README "Learning inside the safe cells"):
# CMA-ES on a linear policy, ~3 minutes, contacts per episode logged; writes out/train/
# (policy.npz, learning_curve.png, episodes.csv, summary.json).
train: $(STAMP)
	$(BIN)/python -m oavc.env.train --minutes 3 --out out/train

clean:
	rm -rf $(VENV) out build *.egg-info
