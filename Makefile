# Two commands do all the set-up on a fresh clone:
#   make run    simulate the default scenario and localize it with every method (prints the results table)
#   make test   run the test suite (what CI runs)
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test install lint bench clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# the CPU build of torch that lies on disk; a plain `torch` would pull a multi-GB CUDA build
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -c constraints.txt -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

run: $(STAMP)
	MUJOCO_GL=egl $(BIN)/simimap run scenes/default.toml --method all --out results/default --force

test: $(STAMP)
	$(BIN)/ruff check sim simimap testbed tests benchmarks
	MUJOCO_GL=egl OMP_NUM_THREADS=1 NUMBA_NUM_THREADS=1 $(BIN)/python -m pytest -q -n 2

lint: $(STAMP)
	$(BIN)/ruff check sim simimap testbed tests benchmarks

clean:
	rm -rf $(VENV) results
