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
	rm -f $(VENV)/.installed-* && touch $@

## run: the default scenario -> results/default.h5 (prints a summary)
run: $(STAMP)
	$(BIN)/align run configs/default.yaml --force

## test: the whole test suite (what CI runs)
test: $(STAMP)
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check src tests scripts

## bench: realisation-steps/s and peak RSS for 1 and 2 workers
bench: $(STAMP)
	$(BIN)/python scripts/bench.py

## figures: example figures for the docs (docs/figures/*.png) from 20 runs of the default scenario
figures: $(STAMP)
	$(BIN)/align run configs/default.yaml --runs 20 --out results/figures-example.h5 --force -q
	$(BIN)/align plot results/figures-example.h5 --out docs/figures --format png --runs 5 --dpi 110

## assignment: every experiment of the assignment (configs/assignment/) and the report
##   results/assignment/report.md (+ .html). Incremental: a result newer than its config, the
##   base and the code is kept; `make -B assignment` recomputes everything.
EXPERIMENTS := lkf-single lkf-mc lkf-p0-small lkf-p0-large lkf-p0-triad lkf-mag ekf ekf-mag drawn-triad
SRC         := $(wildcard src/insalign/*.py)
A_CFG       := configs/assignment
QUICK_SET   := --set duration_s=60 --set monte_carlo.runs=6 --set output.record_every=25

assignment: $(EXPERIMENTS:%=results/assignment/%.h5) results/assignment/observability.json
	$(BIN)/align report results/assignment --configs $(A_CFG)

results/assignment/%.h5: $(A_CFG)/%.yaml $(A_CFG)/base.yaml $(SRC) | $(STAMP)
	$(BIN)/align run $< --out $@ --force -q

results/assignment/observability.json: $(A_CFG)/base.yaml $(SRC) | $(STAMP)
	mkdir -p $(@D)
	$(BIN)/align observability $< --set magnetometer.enabled=true --json > $@.tmp && mv $@.tmp $@

## assignment-quick: the same sweep with 6 runs × 60 s into results/assignment-quick (≈ 1 min)
assignment-quick: $(EXPERIMENTS:%=results/assignment-quick/%.h5) results/assignment-quick/observability.json
	$(BIN)/align report results/assignment-quick --configs $(A_CFG)

results/assignment-quick/%.h5: $(A_CFG)/%.yaml $(A_CFG)/base.yaml $(SRC) | $(STAMP)
	$(BIN)/align run $< --out $@ --force -q $(QUICK_SET)

results/assignment-quick/observability.json: $(A_CFG)/base.yaml $(SRC) | $(STAMP)
	mkdir -p $(@D)
	$(BIN)/align observability $< --set magnetometer.enabled=true --json > $@.tmp && mv $@.tmp $@

## docs: regenerate the generated documentation (bad-input table)
docs: $(STAMP)
	$(BIN)/python scripts/bad_inputs_table.py

clean:
	rm -rf $(VENV) build src/*.egg-info
