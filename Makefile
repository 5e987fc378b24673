# Two commands on a fresh machine: `make run` and `make test` (see README.md).
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
STAMP   = $(VENV)/.installed

.PHONY: run test reproduce bench env clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

env: $(STAMP)

run: $(STAMP)
	$(BIN)/roa validate studies/swing.yaml
	$(BIN)/roa simulate studies/swing.yaml --phi x1=0 --phi x2=-0.5 --phi x1=0.45 --phi x2=0.78

test: $(STAMP)
	OPENBLAS_NUM_THREADS=1 $(BIN)/python -m pytest -q

reproduce: $(STAMP)
	OPENBLAS_NUM_THREADS=1 $(BIN)/python -m pytest -q -m reproduce

bench: $(STAMP)
	$(BIN)/pip install --quiet 'jitcdde>=1.8'
	$(BIN)/python bench/run.py

clean:
	rm -rf $(VENV) build *.egg-info
