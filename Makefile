# Every target creates the virtualenv it needs (.venv, or $(VENV)).
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.kinegrasp-installed
# The tested versions: a new release of a dependency cannot change what make and CI run.
CONSTRAINTS := constraints.txt

.PHONY: install demo test test-fast bench lint clean constraints

$(STAMP): pyproject.toml $(CONSTRAINTS)
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c $(CONSTRAINTS) -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

## Solve paper Example 1 (planar two-finger hand, ellipse), print the ranked table, replay
## the 4 best in MuJoCo (docs/simulate.md); then Example 2 with the robust preset
## (configs/example2_robust.yaml, docs/robustness.md), whose grasps hold in the replay.
demo: $(STAMP)
	$(BIN)/kinegrasp validate configs/example1.yaml
	$(BIN)/kinegrasp solve configs/example1.yaml --restarts 32 -o results/demo_example1.h5
	$(BIN)/kinegrasp check results/demo_example1.h5
	$(BIN)/kinegrasp simulate results/demo_example1.h5 --grasps 4
	$(BIN)/kinegrasp solve configs/example2_robust.yaml --restarts 4 -o results/demo_example2_robust.h5
	$(BIN)/kinegrasp check results/demo_example2_robust.h5
	$(BIN)/kinegrasp simulate results/demo_example2_robust.h5

## The whole test suite, slow solver tests included.
test: $(STAMP)
	OMP_NUM_THREADS=1 $(BIN)/python -m pytest -q

test-fast: $(STAMP)
	OMP_NUM_THREADS=1 $(BIN)/python -m pytest -q -m "not slow"

## Throughput figures (not tests): prints a table and writes benchmarks/out/bench.json.
## BENCH_ARGS="--repeat 5" reports the medians of five runs.
BENCH_ARGS ?=
bench: $(STAMP)
	$(BIN)/python benchmarks/bench.py --out benchmarks/out/bench.json $(BENCH_ARGS)

lint: $(STAMP)
	$(BIN)/ruff check kinegrasp_cli tests benchmarks

## Re-pin constraints.txt to today's releases within pyproject's ranges (then run make test).
constraints:
	rm -rf .venv-constraints
	$(PYTHON) -m venv .venv-constraints
	.venv-constraints/bin/python -m pip install --quiet --upgrade pip
	.venv-constraints/bin/python -m pip install --quiet '.[dev]'
	{ sed -n '1,2p' $(CONSTRAINTS); .venv-constraints/bin/python -m pip freeze --exclude kinegrasp_cli \
	  | grep -v '^-e\|@ file'; } > $(CONSTRAINTS).new
	mv $(CONSTRAINTS).new $(CONSTRAINTS)
	rm -rf .venv-constraints

clean:
	rm -rf $(VENV) results benchmarks/out .pytest_cache
