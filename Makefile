# Two commands for a newcomer: `make demo` and `make test`. Everything else is optional.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
DEMO_OUT ?= demo-output

.PHONY: demo test lint install firmware bench clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -c constraints.txt -e '.[dev]'
	# the rig's compiled tracking loops into numba's cache: the first rig record starts at once
	$(BIN)/python -c 'from visemecap.rig.tracking.pipeline import compile_tracking as c; c()'
	# and the synthesis' (the first synthesize_batch would compile for seconds)
	$(BIN)/python -c 'from visemecap.toolkit.synthesis.stacked import compile_synthesis as c; c()'
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 --dist loadfile --durations=15

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

demo: $(STAMP)
	$(BIN)/python -m visemecap.toolkit.demo --out $(DEMO_OUT)

firmware:
	$(MAKE) -C rig/firmware/metronome

bench: $(STAMP)
	for b in benchmarks/*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) $(DEMO_OUT) build *.egg-info
