# insalign — make targets. Every target creates .venv on first use.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-$(shell sha1sum pyproject.toml | cut -c1-12)

.PHONY: run test lint bench clean figures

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

clean:
	rm -rf $(VENV) build src/*.egg-info
