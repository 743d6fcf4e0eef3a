# bathy_lc_ros — the two commands of the quick start are `make demo` and `make test`.
SHELL := /bin/bash
ENV := source scripts/env.sh &&
OUT ?= out/demo
SEED ?= 1
PYTEST_ARGS ?= -n 2 --dist loadfile  # two workers (pytest-xdist), each file in one

.PHONY: setup demo test bench clean

setup:  ## create/update .venv, Debian deps, and colcon-build msg_defs + the package into install/
	@scripts/setup_env.sh

demo: setup  ## simulate the demo mission, detect loop closures, optimise, write a report
	$(ENV) bathy-lc simulate --preset demo --seed $(SEED) --output $(OUT)/mission --overwrite
	$(ENV) bathy-lc process $(OUT)/mission --output $(OUT)/processed --report $(OUT)/report --overwrite

test: setup  ## the test suite (what CI runs)
	$(ENV) python -m pytest test $(PYTEST_ARGS)

bench: setup  ## benchmarks (long; not part of the test suite); results in bench/results/
	$(ENV) python bench/run_all.py

clean:
	rm -rf build install log out
