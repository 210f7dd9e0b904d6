# Two commands do all the set-up on a fresh machine:
#   make run    # create .venv, install pinned dependencies, run the main job
#   make test   # same set-up, then lint and the test suite
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup run test reproduce clean

setup: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -c constraints.txt -e ".[test,bench]"
	touch $(STAMP)

# The main job: 4096 members with d v_plateau / d(m, C, E, sigma0) each, then its report
# (DIR/report/report.md). A rerun continues an interrupted sweep (--resume), or just
# re-assembles the table of a finished one; after the config (or a default) changed, it
# starts the sweep over (--replace).
SWEEP_OUT := results/four_params
run: setup
	$(BIN)/lugre-jax sweep sweeps/four_params.toml --out $(SWEEP_OUT) \
		$(if $(wildcard $(SWEEP_OUT)/manifest.json),--resume --replace,)
	$(BIN)/lugre-jax report $(SWEEP_OUT)

reproduce: setup
	$(BIN)/lugre-jax reproduce --out results/paper

# Two pytest processes, a test file each at a time: the suite is mostly compiling, one
# core per process; the compiled solves are shared through the persistent cache.
test: setup
	$(BIN)/ruff check lugre_jax tests benchmarks
	$(BIN)/python -m pytest -q -n 2 --dist loadfile --durations=25

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
