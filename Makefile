# Two commands do all the set-up: `make run` and `make test`.
# Both create .venv when it is missing and (re)install the package when pyproject.toml changes.

PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
TESTED := $(VENV)/.installed-test

.PHONY: run test bench results results-all bytecode clean

# What running needs (the package and its own dependencies), and the planner's world compiled.
$(STAMP): pyproject.toml
	@echo "maggie-hw: installing into $(VENV) (once; about 90 s, then 25 s compiling)..."
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e .
	@$(BIN)/python -c "from maggie_hw.planning.fast_world import compile_now; \
		print(f'maggie-hw: the planner compiled its world ({compile_now():.0f} s, once)')"
	@touch $(STAMP)

# ... and what testing needs besides (pytest, the linters, Ray and Optuna, Playwright, canopen).
$(TESTED): pyproject.toml $(STAMP)
	@echo "maggie-hw: installing the test tools into $(VENV) (once)..."
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[test]'
	@touch $(TESTED)

# The package's bytecode, written once: an editable install is not compiled by pip, and where
# PYTHONDONTWRITEBYTECODE is set every process (each maggied, each maggie command) would
# compile the package anew as it starts. Only what changed since is compiled again.
bytecode: $(STAMP)
	@$(BIN)/python -m compileall -q maggie_hw

run: bytecode
	$(BIN)/maggie simulate --compare
	$(BIN)/maggie run --hours 1 --lockstep

# The layering contract, lint and types first (seconds), then the suite, a test file to a
# worker, two at a time (most tests wait on processes: 1.5 times faster on 2 cores).
WORKERS ?= 2
test: $(TESTED) bytecode
	$(BIN)/lint-imports --no-cache
	$(BIN)/ruff check .
	$(BIN)/mypy
	$(BIN)/python -m pytest -n $(WORKERS) --dist loadfile

bench: $(STAMP)
	$(BIN)/python bench/sim_speed.py
	$(BIN)/python bench/can_stack.py
	$(BIN)/python bench/agreement.py

# The simulator's tables in docs/, printed afresh into them (tests check the fast ones).
results: bytecode
	$(BIN)/python bench/results.py

results-all: bytecode
	$(BIN)/python bench/results.py --all

clean:
	rm -rf $(VENV) build *.egg-info
