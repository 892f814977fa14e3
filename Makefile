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

# Into runs/ (ignored by git): following the README leaves the committed references alone; `make results` alone
# rewrites them. Exit 1 is a design failure (not verified, not certified): the report is written and says which,
# so `make run` reports it and succeeds; bad input (exit 2) or a crash fails the target.
RUN_OUT ?= runs/worksheet
run: $(STAMP)
	$(BIN)/maglev-opt run problems/worksheet.toml --out $(RUN_OUT) || { rc=$$?; [ $$rc -eq 1 ] && \
	  echo "make run: a design failed its checks (exit 1); see $(RUN_OUT)/report.html"; [ $$rc -eq 1 ]; }

# One pytest worker per core (pytest-xdist); a file's tests stay on one worker, so its module fixtures
# (one fast `run` shared by the report tests) run once. TEST_WORKERS=0 runs them in this process.
TEST_WORKERS ?= auto
test: $(STAMP)
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile --durations=25

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile -m "not slow"

lint: $(STAMP)
	$(BIN)/ruff check maglev_opt tests

# make bench SECTIONS="vehicle certificates": only those sections (words of their names)
bench: $(STAMP)
	$(BIN)/python benchmarks/bench.py $(SECTIONS)

# Reference results of every problem, each directory rebuilt from nothing. The export stage of
# problems/transrapid.toml (C at 4 kHz with its proofs, about 14 min) dominates; WORKERS splits the sweep and the tuning starts.
WORKERS ?= 2
results: $(STAMP)
	for p in problems/*.toml; do \
	  name=$$(basename $$p .toml); rm -rf results/$$name; \
	  $(BIN)/maglev-opt run $$p --out results/$$name --workers $(WORKERS) || [ $$? -eq 1 ] || exit 1; \
	done
	# The worksheet's controller made digital at 4 kHz: the run's export stage (C, host and Cortex-M4 proofs), about 5 min.
	rm -rf results/worksheet_4khz
	$(BIN)/maglev-opt run problems/worksheet.toml --set 'controller.sample_rate="4 kHz"' --set 'problem.name="worksheet_4khz"' \
	  --out results/worksheet_4khz || [ $$? -eq 1 ]

clean:
	rm -rf $(VENV) .pytest_cache runs site
