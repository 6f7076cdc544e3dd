# Set-up and the two commands of the README. Everything lives in .venv.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
TORCH_WHEEL := $(firstword $(wildcard /opt/wheels/torch-2.13.0+cpu-*.whl))

.PHONY: setup demo test lint bench clean

$(BIN)/quietframe: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	@# The CPU build of torch first, where this machine has it on disk; otherwise the
	@# CPU wheel index, so no multi-GB CUDA build is pulled in.
	@if [ -n "$(TORCH_WHEEL)" ]; then \
	  $(BIN)/pip install --quiet "$(TORCH_WHEEL)"; \
	else \
	  $(BIN)/pip install --quiet torch --index-url https://download.pytorch.org/whl/cpu \
	    || $(BIN)/pip install --quiet torch; \
	fi
	$(BIN)/pip install --quiet -e ".[test,report,mujoco]"
	@touch $@

setup: $(BIN)/quietframe

# The main job on the embedded default: a 20-trial campaign on the simulated cell (resumes if
# runs/sim.json exists), then its report.
demo: setup
	$(BIN)/quietframe run configs/sim.toml --state runs/sim.json
	$(BIN)/quietframe report runs/sim.json --out runs/sim-report

# Two pytest-xdist workers (one per core of the 2-core machine the suite is sized for); a test
# file stays on one worker, so its module-scoped campaigns are run once. The 15 slowest tests
# are listed at the end (the suite's time is a goal of issue 16).
test: setup
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q -n 2 --dist loadfile --durations=15

lint: setup
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV)
