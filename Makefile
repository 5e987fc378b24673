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

# The paper's swing-equation study (ex:swingEq) end to end, into one run file: the primary
# star scan of the four families (fig:p1_p2_plane), a grid map of the constant family
# (fig:ROA_pixel), secondary functions (fig:Secondary), the bifurcation analysis with its
# periodic orbits (fig:limit_cycles), the sweep over tau (fig:limit_cycles_norms), the two
# test functions of fig:ROA_pixel, and the report with every figure.
run: $(STAMP)
	mkdir -p $(RUN_DIR) && rm -f $(SWING)
	$(BIN)/roa validate studies/swing.yaml
	$(BIN)/roa scan studies/swing.yaml -o $(SWING) --families constant,jump,cos,sin --quiet
	$(BIN)/roa scan studies/swing.yaml -o $(SWING) --families constant --scheme grid \
	    --grid p1=-1.5:1.5:41 --grid p2=-1.5:1.5:41 --quiet
	$(BIN)/roa secondary $(SWING) --quiet
	$(BIN)/roa bifurcate studies/swing.yaml -o $(SWING)
	$(BIN)/roa sweep studies/swing.yaml -o $(SWING) --half-rays --quiet
	$(BIN)/roa test studies/swing.yaml --phi x1=0 --phi x2=-0.5 --run $(SWING)
	$(BIN)/roa test studies/swing.yaml --phi x1=0.45 --phi x2=0.78 --run $(SWING)
	$(BIN)/roa report $(SWING) --plots $(RUN_DIR)/figures
	@echo "Run file: $(SWING); figures: $(RUN_DIR)/figures/"

# The tests run in one worker process per core (pytest-xdist), a test module per worker
# (--dist loadscope keeps a module's fixtures in one process): on a 2-core machine with a cold
# numba cache this takes 5 min instead of 9. TEST_WORKERS=0 runs them in this process.
TEST_WORKERS ?= auto
test: $(STAMP)
	OPENBLAS_NUM_THREADS=1 $(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadscope

reproduce: $(STAMP)
	OPENBLAS_NUM_THREADS=1 $(BIN)/python -m pytest -q -m reproduce

bench: $(STAMP)
	$(BIN)/pip install --quiet 'jitcdde>=1.8'
	$(BIN)/python bench/run.py

clean:
	rm -rf $(VENV) build *.egg-info
