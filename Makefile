# Two set-up commands: `make demo` and `make test`. Both bootstrap .venv from nothing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench campaign compare clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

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

# The safety campaign: 10 seeds of both paper scenarios with oavc + MPC, 60 s each (fails on a contact).
campaign: $(STAMP)
	$(BIN)/oavc batch scenarios/paper_moving_target.toml scenarios/paper_barricade.toml \
		--seeds 10 --planners oavc --workers 2 --out out/campaign

# Every registered planner on the moving-target scenario (the baselines do collide: exit 1 is expected).
compare: $(STAMP)
	-$(BIN)/oavc compare scenarios/paper_moving_target.toml --seeds 10 --workers 2

clean:
	rm -rf $(VENV) out build *.egg-info
