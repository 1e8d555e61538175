# cnfctl — every target bootstraps .venv itself on first use.
PY      ?= python3.11
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
# pytest workers for `make test` (CI machines have 2 cores)
JOBS    ?= 2

.PHONY: demo browser test test-slow test-slurm slurm-up slurm-down bench faults study verify lint format clean-venv

$(STAMP): pyproject.toml
	@command -v $(PY) >/dev/null || { echo "error: $(PY) not found — cnfctl needs Python 3.11 (set PY=/path/to/python3.11)"; exit 1; }
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	# torch first and pinned: 2.13.0 is the CPU build; anything else pulls CUDA wheels.
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e ".[dev]"
	@touch $(STAMP)

## demo: the point-mass consensus demo of Fig. 4 (writes runs/demo/..., logs to runs/mlflow.db)
demo: $(STAMP)
	$(BIN)/cnfctl demo pointmass --n 4

## browser: what the headless-browser tests of `cnfctl ui` need (tests/test_ui_browser.py; they
## skip without it): Debian's chromium (root, apt) and playwright (the `ui` extra), which drives
## that chromium (playwright's own browser downloads are not used)
BROWSER := $(VENV)/.browser
browser: $(BROWSER)

$(BROWSER): $(STAMP)
	@command -v chromium >/dev/null || { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium; }
	$(BIN)/pip install --quiet -e ".[dev,ui]"
	@touch $(BROWSER)

## test: the test suite and the package's doctests (about 8 min on 2 cores)
test: $(STAMP)
	$(BIN)/ruff check cnfctl tests bench scripts
	$(BIN)/ruff format --check cnfctl tests bench scripts
	$(BIN)/pytest -q -n $(JOBS) --dist loadgroup -m "not slow"

## test-slow: the long checks (e.g. the scripted controller over 20 seeded episodes)
test-slow: $(STAMP)
	$(BIN)/pytest -q -m slow

## test-slurm: launcher=slurm against a real Slurm cluster (tests/test_slurm.py, ~8 min); if no
## cluster answers, first starts the local one-node cluster (scripts/slurm-local.sh up: root, apt)
test-slurm: $(STAMP)
	@sinfo >/dev/null 2>&1 || scripts/slurm-local.sh up
	$(BIN)/pytest -q -m slow tests/test_slurm.py

## slurm-up / slurm-down: start / stop and remove the local one-node Slurm cluster
slurm-up:
	scripts/slurm-local.sh up

slurm-down:
	scripts/slurm-local.sh down

## bench: speed benchmarks, ratios measured side by side in one run: their figures go into
## results/bench/figures.json (bench/figures.py), the printed output into results/bench/output.txt,
## and the README's bench table is written from the figures (scripts/bench_table.py)
BENCHES := bench/controllers.py bench/env.py bench/train.py
bench: SHELL := /bin/bash
bench: .SHELLFLAGS := -o pipefail -c
bench: $(STAMP)
	@mkdir -p results/bench
	for b in $(BENCHES); do echo "$(BIN)/python $$b"; PYTHONUNBUFFERED=1 $(BIN)/python $$b 2>&1 || exit 1; done | tee results/bench/output.txt
	$(BIN)/python scripts/bench_table.py

## faults: replay every known fault against cnfctl and say what each left behind (not a benchmark)
faults: $(STAMP)
	$(BIN)/python bench/faults.py $(ARGS)

## study: the study's main plan, restartable (cnfctl study; ARGS="plan=levers", "KEY=VALUE ..." for every run)
study: $(STAMP)
	$(BIN)/cnfctl study $(ARGS)

## verify: cnfctl verify on seed 0 of every entry of both plans (conf/study.yaml, conf/levers.yaml), 2 epochs each
## (docs/experiments.md, "Checking a run"); the lines, command, commit and machine in results/verify/
verify: $(STAMP)
	$(BIN)/cnfctl verify --study epochs=2 progress=false --out results/verify

lint: $(STAMP)
	$(BIN)/ruff check cnfctl tests bench scripts
	$(BIN)/ruff format --check cnfctl tests bench scripts

format: $(STAMP)
	$(BIN)/ruff format cnfctl tests bench scripts
	$(BIN)/ruff check --fix cnfctl tests bench scripts

clean-venv:
	rm -rf $(VENV)
