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

RUN_DIR ?= out
SWING   = $(RUN_DIR)/swing.h5

# The paper's swing-equation study (ex:swingEq): primary scan of the four families of
# fig:p1_p2_plane, secondary functions, bifurcation analysis, and the report with figures.
run: $(STAMP)
	mkdir -p $(RUN_DIR) && rm -f $(SWING)
	$(BIN)/roa validate studies/swing.yaml
	$(BIN)/roa scan studies/swing.yaml -o $(SWING) --families constant,jump,cos,sin
	$(BIN)/roa secondary $(SWING)
	$(BIN)/roa bifurcate studies/swing.yaml -o $(SWING)
	$(BIN)/roa report $(SWING) --plots $(RUN_DIR)/figures
	@echo "Run file: $(SWING); figures: $(RUN_DIR)/figures/"

test: $(STAMP)
	OPENBLAS_NUM_THREADS=1 $(BIN)/python -m pytest -q

reproduce: $(STAMP)
	OPENBLAS_NUM_THREADS=1 $(BIN)/python -m pytest -q -m reproduce

bench: $(STAMP)
	$(BIN)/pip install --quiet 'jitcdde>=1.8'
	$(BIN)/python bench/run.py

clean:
	rm -rf $(VENV) build *.egg-info
