# insalign — make targets. Every target creates .venv on first use.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-$(shell sha1sum pyproject.toml | cut -c1-12)

.PHONY: run test lint bench clean figures assignment assignment-quick docs

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	$(BIN)/align precompile
	rm -f $(VENV)/.installed-* && touch $@

## run: the default scenario -> results/default.h5 (prints a summary)
run: $(STAMP)
	$(BIN)/align run configs/default.yaml --force

## test: the whole test suite (what CI runs), test files spread over the cores (pytest-xdist;
##   ≈ 12 min on 2 cores, ≈ 24 min of CPU in all: make test PYTEST_ARGS= runs it in one process)
PYTEST_ARGS ?= -n auto --dist loadfile
test: $(STAMP)
	$(BIN)/python -m pytest -q $(PYTEST_ARGS)

lint: $(STAMP)
	$(BIN)/ruff check src tests scripts

## bench: realisation-steps/s, peak RSS and roofline ratio for 1 and 2 workers, both engines,
##   LKF/EKF with and without magnetometer, the default scenario's warm and cold start, the log
##   commands (process, characterise, precompile) and the align design search.
##   The 1000 runs x 1 h target: make bench BENCH_ARGS=--target
BENCH_ARGS ?= --roofline --variants --start --commands --design
bench: $(STAMP)
	$(BIN)/python scripts/bench.py $(BENCH_ARGS)

## figures: example figures for the docs (docs/figures/*.png) from 20 runs of the default scenario
figures: $(STAMP)
	$(BIN)/align run configs/default.yaml --runs 20 --out results/figures-example.h5 --force -q
	$(BIN)/align plot results/figures-example.h5 --out docs/figures --format png --runs 5 --dpi 110

## assignment: every experiment of the assignment (configs/assignment/) and the report
##   $(ASSIGN_DIR)/report.md (+ .html, figures/). Incremental: a result newer than its config, the
##   base and the simulation code is kept; `make -B assignment` recomputes everything.
##   Output directories: make assignment ASSIGN_DIR=/tmp/a, make assignment-quick QUICK_DIR=/tmp/q.
##   The experiments are the scenarios of configs/assignment/ (every *.yaml but base.yaml, the rule
##   align report --configs applies too): a new file there is a new experiment of both.
A_CFG       := configs/assignment
EXPERIMENTS := $(filter-out base,$(basename $(notdir $(wildcard $(A_CFG)/*.yaml))))
# what the results depend on: everything but the modules that only read them
SRC         := $(filter-out src/insalign/report/% src/insalign/analysis/% src/insalign/cli/%,$(wildcard src/insalign/*.py src/insalign/*/*.py))
ASSIGN_DIR  ?= results/assignment
QUICK_DIR   ?= results/assignment-quick
QUICK_RUNS   = 6
QUICK_S      = 60
# a turntable profile (motion.kind: positions) sets its own length; the quick sweep keeps it. The
# project says what the motion is after base: and the defaults (a grep of the file misses a base:)
QUICK_LEN    = $(if $(filter positions,$(shell $(BIN)/align check $< --key motion.kind)),,--set duration_s=$(QUICK_S))
QUICK_SET    = $(QUICK_LEN) --set monte_carlo.runs=$(QUICK_RUNS) --set output.record_every=25 --n-jobs 1

assignment: $(EXPERIMENTS:%=$(ASSIGN_DIR)/%.h5) $(ASSIGN_DIR)/observability.json
	$(BIN)/align report $(ASSIGN_DIR) --configs $(A_CFG)

$(ASSIGN_DIR)/%.h5: $(A_CFG)/%.yaml $(A_CFG)/base.yaml $(SRC) | $(STAMP)
	$(BIN)/align run $< --out $@ --force -q

$(ASSIGN_DIR)/observability.json: $(A_CFG)/base.yaml $(SRC) | $(STAMP)
	mkdir -p $(@D)
	$(BIN)/align observability $< --set magnetometer.enabled=true --json > $@.tmp && mv $@.tmp $@

## assignment-quick: the same sweep with 6 runs × 60 s (lkf-single: 1 run) into $(QUICK_DIR) (about 1 min)
assignment-quick: $(EXPERIMENTS:%=$(QUICK_DIR)/%.h5) $(QUICK_DIR)/observability.json
	$(BIN)/align report $(QUICK_DIR) --configs $(A_CFG)

$(QUICK_DIR)/lkf-single.h5: QUICK_RUNS = 1

$(QUICK_DIR)/%.h5: $(A_CFG)/%.yaml $(A_CFG)/base.yaml $(SRC) | $(STAMP)
	$(BIN)/align run $< --out $@ --force -q $(QUICK_SET)

# the Riccati horizon of the observability analysis is the runs' duration
$(QUICK_DIR)/observability.json: $(A_CFG)/base.yaml $(SRC) | $(STAMP)
	mkdir -p $(@D)
	$(BIN)/align observability $< --set magnetometer.enabled=true --set duration_s=$(QUICK_S) --json > $@.tmp \
		&& mv $@.tmp $@

## docs: regenerate the generated documentation (bad-input table, results schema)
docs: $(STAMP)
	$(BIN)/python scripts/bad_inputs_table.py
	$(BIN)/python scripts/schema_doc.py

clean:
	rm -rf $(VENV) build src/*.egg-info
