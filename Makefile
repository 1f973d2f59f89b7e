# Two commands do all the set-up on a fresh clone: `make demo` and `make test`.
# Each creates (or reuses) the virtual environment .venv and installs the package into it.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test nightly bench lint clean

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

nightly: $(STAMP)
	$(BIN)/python -m pytest -q -m nightly

bench: $(STAMP)
	$(BIN)/smcilc bench

lint: $(STAMP)
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) build *.egg-info
