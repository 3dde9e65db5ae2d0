PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
OUT ?= results

.PHONY: paper test bench dem clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

# `segen compile`: the kernels compiled once at install (numba's cache and the run's
# ahead-of-time twins, segen.aot) rather than inside the first run or test
$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e .
	$(BIN)/segen compile
	touch $@

$(VENV)/.installed-test: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e '.[test]'
	$(BIN)/segen compile
	touch $@ $(VENV)/.installed

$(VENV)/.installed-dem: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e '.[dem]'
	touch $@ $(VENV)/.installed

paper: $(VENV)/.installed
	$(BIN)/segen paper -o $(OUT)

test: $(VENV)/.installed-test
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/mypy src
	$(BIN)/python -m pytest -q

bench: $(VENV)/.installed
	$(BIN)/python benchmarks/bench_paper_runs.py

# The DEM reference dataset (validation/dem/): each config is run in LAMMPS into
# $(DEM_OUT)/NAME (dumps stay there), its input, run.json, plate table and log summary
# are recorded in validation/dem/NAME, then coarse-grained and compared with the
# continuum model. A run that finished (DEM_OUT/NAME/DONE) is not run again.
DEM_OUT ?= dem-runs
DEM_CONFIGS := $(wildcard validation/dem/*.toml)

dem: $(VENV)/.installed-dem
	@set -e; for cfg in $(DEM_CONFIGS); do \
	  name=$$(basename $$cfg .toml); run=$(DEM_OUT)/$$name; rec=validation/dem/$$name; \
	  $(BIN)/segen dem $$cfg -o $$run --record $$rec; \
	  $(BIN)/segen coarse-grain $$run/dumps/particles.dump -o $$rec/fields.nc; \
	  $(BIN)/segen dem-compare $$run -o $$rec; \
	done

clean:
	rm -rf $(VENV) results .pytest_cache .mypy_cache .ruff_cache
