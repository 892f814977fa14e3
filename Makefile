# maglev-opt: `make install` once, then `make run` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install run test test-fast lint bench results clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

run: $(STAMP)
	$(BIN)/maglev-opt analytic problems/worksheet.toml --out results/worksheet

test: $(STAMP)
	$(BIN)/python -m pytest -q

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow"

lint: $(STAMP)
	$(BIN)/ruff check maglev_opt tests

bench: $(STAMP)
	$(BIN)/python -m maglev_opt.bench

results: $(STAMP)
	$(BIN)/maglev-opt analytic problems/worksheet.toml --out results/worksheet

clean:
	rm -rf $(VENV) .pytest_cache
