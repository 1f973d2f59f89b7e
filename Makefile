# Two commands do all the set-up on a fresh clone: `make demo` and `make test`.
# Each creates (or reuses) the virtual environment .venv and installs the package into it.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test nightly baselines bench lint docs clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/smcilc fmus build
	$(BIN)/smcilc fmus list
	$(BIN)/smcilc reproduce --out results/reproduce

test: $(STAMP)
	$(BIN)/python -m pytest -q

# The nightly regression: both bundled suites on 2 Dask workers (JUnit + HTML under results/nightly/), then the
# pytest nightly marker; fails if either fails (exit status of `smcilc regress`: 1 fail, 2 stale baseline, 3 error).
nightly: $(STAMP)
	$(BIN)/smcilc regress nightly --workers 2 --out results/nightly; s1=$$?; \
	$(BIN)/smcilc regress paper --workers 2 --out results/nightly/paper; s2=$$?; \
	$(BIN)/python -m pytest -q -m nightly; s3=$$?; \
	test $$s1 -eq 0 -a $$s2 -eq 0 -a $$s3 -eq 0

# Refresh the bundled baselines after an intended change; review with `git diff cosim/suites/baselines`.
baselines: $(STAMP)
	$(BIN)/smcilc regress nightly --workers 2 --update-baseline --out results/nightly
	$(BIN)/smcilc regress paper --workers 2 --update-baseline --out results/nightly/paper

bench: $(STAMP)
	$(BIN)/smcilc bench

lint: $(STAMP)
	$(BIN)/ruff check .

# The generated pages of docs/ (CLI reference, scenario keys) from the code; tests/test_docs.py fails when they drift.
docs: $(STAMP)
	$(BIN)/python docs/generate.py

clean:
	rm -rf $(VENV) build *.egg-info
