# Two commands do all the set-up on a fresh machine:
#   make run    # the whole study on the built-in plant -> results/
#   make test   # the test suite
PY      ?= python3.11
VENV    := .venv
BIN     := $(VENV)/bin
OUT     ?= results
TEST_WORKERS ?= 2  # pytest processes (`make test TEST_WORKERS=0`: one, in this process)
ARGS    ?=

.PHONY: run quick test bench figures clean

$(BIN)/usv-nmpc: pyproject.toml
	@command -v $(PY) >/dev/null 2>&1 || { echo "error: $(PY) not found; install Python 3.11 or run 'make PY=/path/to/python3.11'"; exit 1; }
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --upgrade --quiet pip
	$(BIN)/pip install --quiet -e '.[dev,ros,cluster]'
	$(BIN)/pip install --quiet --no-deps --no-build-isolation -e examples/twinboat  # the example boat plugin (tests)
	@touch $@

$(VENV): $(BIN)/usv-nmpc

run: $(VENV)
	$(BIN)/usv-nmpc reproduce --out $(OUT) $(ARGS)

quick: $(VENV)
	$(BIN)/usv-nmpc reproduce --out $(OUT)-quick --quick $(ARGS)

test: $(VENV)
	$(BIN)/python -m pytest -q --durations=20 -n $(TEST_WORKERS) $(ARGS)

bench: $(VENV)
	@for b in benchmarks/*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

# The README's docs/results/*.png from a finished study in $(OUT), each at most 150 KiB.
figures: $(VENV)
	$(BIN)/python -c "import sys; from usv_nmpc.experiments.report.readme_figures import main; sys.exit(main('$(OUT)'))"

clean:
	rm -rf $(VENV) build src/*.egg-info
