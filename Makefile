# Two commands do all the set-up on a fresh clone: `make demo` and `make test`.
# Each creates (or reuses) the virtual environment .venv and installs the package into it (extras test + dev).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
PINNED := $(VENV)/.pinned

.PHONY: demo test nightly baselines bench lint docs wheel check-install clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

# The versions the bundled baselines were made with (constraints.txt): the nightly regression compares with them.
$(PINNED): $(STAMP) constraints.txt
	$(BIN)/python -m pip install --quiet -c constraints.txt -e '.[dev]'
	touch $(PINNED)

demo: $(STAMP)
	$(BIN)/smcilc fmus build
	$(BIN)/smcilc fmus list
	$(BIN)/smcilc reproduce --out results/reproduce

# Two pytest-xdist workers, a test file each at a time (module fixtures stay per file; the FMUs are built once).
test: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 --dist loadfile

# The nightly regression: both bundled suites on 2 Dask workers (JUnit + HTML under results/nightly/), then the
# pytest nightly marker (the external-cluster tests among them); fails if either fails (exit status of `smcilc regress`:
# 1 fail or stale baseline, 2 bad suite/baseline/option, 3 error: plant, worker, cluster, version skew).
nightly: $(PINNED)
	$(BIN)/smcilc regress nightly --workers 2 --out results/nightly; s1=$$?; \
	$(BIN)/smcilc regress paper --workers 2 --out results/nightly/paper; s2=$$?; \
	$(BIN)/python -m pytest -q -m nightly; s3=$$?; \
	test $$s1 -eq 0 -a $$s2 -eq 0 -a $$s3 -eq 0

# Refresh the bundled baselines after an intended change: rewrites the cases that did not pass (use
# `--update-baseline=all` by hand to rewrite every case); review with `git diff cosim/suites/baselines`.
baselines: $(PINNED)
	$(BIN)/smcilc regress nightly --workers 2 --update-baseline --out results/nightly
	$(BIN)/smcilc regress paper --workers 2 --update-baseline --out results/nightly/paper

bench: $(STAMP)
	$(BIN)/smcilc bench

lint: $(STAMP)
	$(BIN)/ruff check .

# The generated pages of docs/ (CLI reference, scenario keys) from the code; tests/test_docs.py fails when they drift.
docs: $(STAMP)
	$(BIN)/python docs/generate.py

# The wheel, built once from the tracked files into dist/ (tests/test_install.py and check-install take it
# from $$SMCILC_WHEEL, as .ci/run passes it).
wheel: $(STAMP)
	rm -rf dist
	$(BIN)/python tests/wheel_build.py dist

# A pip user's install path: the wheel in a fresh venv outside the checkout, the README's commands from a scratch
# folder (tests/install_check.py).
check-install: $(STAMP)
	$(BIN)/python tests/install_check.py

clean:
	rm -rf $(VENV) build dist *.egg-info
