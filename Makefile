PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
OUT ?= results
# Every package the Makefile installs has its exact version in lock/ (pip-compile output,
# docs/development.md): run.txt for `make paper`, dem.txt for `make dem`, test.txt for
# `make test`; pip.txt the pip that installs them. pyproject.toml keeps the ranges for
# those who install segen as a library.
LOCK := lock
# The suite on every core (pytest-xdist), a test file's tests on one worker, so that its
# module fixtures (a LAMMPS run, a finished study) are made once; PYTEST_PARALLEL= runs
# it in one process.
PYTEST_PARALLEL ?= -n auto --dist loadfile
PIP = $(1)/bin/python -m pip install -q --no-input

.PHONY: paper test bench dem docs clean lock test-latest test-oldest

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(call PIP,$(VENV)) -r $(LOCK)/pip.txt

# One lock into the environment, then segen itself with nothing resolved (--no-deps) and
# built by the locked setuptools (--no-build-isolation): nothing unlocked is installed.
# `segen compile`: the kernels compiled once at install (numba's cache and the run's
# ahead-of-time twins, segen.aot) rather than inside the first run or test.
define INSTALL
	$(call PIP,$(VENV)) -r $(1)
	$(call PIP,$(VENV)) --no-deps --no-build-isolation -e .
endef

$(VENV)/.installed: $(LOCK)/run.txt pyproject.toml | $(BIN)/python
	$(call INSTALL,$(LOCK)/run.txt)
	$(BIN)/segen compile
	touch $@

$(VENV)/.installed-test: $(LOCK)/test.txt pyproject.toml | $(BIN)/python
	$(call INSTALL,$(LOCK)/test.txt)
	$(BIN)/segen compile
	touch $@ $(VENV)/.installed

$(VENV)/.installed-dem: $(LOCK)/dem.txt pyproject.toml | $(BIN)/python
	$(call INSTALL,$(LOCK)/dem.txt)
	touch $@ $(VENV)/.installed

paper: $(VENV)/.installed
	$(BIN)/segen paper -o $(OUT)

test: $(VENV)/.installed-test
	$(BIN)/python $(LOCK)/versions.py check $(LOCK)/test.txt
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/mypy src
	$(BIN)/mkdocs build --quiet --strict
	$(BIN)/python -m pytest -q $(PYTEST_PARALLEL)

# The documentation site (docs/ -> site/; warnings are errors).
docs: $(VENV)/.installed-test
	$(BIN)/mkdocs build --strict

# The CVODE competitor of the benchmark runs in its own environment: sundials4py (the
# SUNDIALS bindings) needs Python >= 3.12, the project stays on 3.11. CVODE_PY is that
# interpreter: python3.12 on the PATH, else pyenv's newest 3.12.
CVODE_PY ?= $(shell command -v python3.12 >/dev/null 2>&1 && python3.12 --version >/dev/null 2>&1 \
	&& echo python3.12 || { v=$$(pyenv versions --bare 2>/dev/null | grep '^3\.12' | tail -1); \
	[ -n "$$v" ] && echo "env PYENV_VERSION=$$v python3.12" || echo python3.12; })
CVODE_VENV := .venv-cvode
CVODE_REQ := benchmarks/cvode/requirements.txt

$(CVODE_VENV)/.installed: $(CVODE_REQ) $(LOCK)/pip.txt
	rm -rf $(CVODE_VENV)
	$(CVODE_PY) -m venv $(CVODE_VENV)
	$(call PIP,$(CVODE_VENV)) -r $(LOCK)/pip.txt
	$(call PIP,$(CVODE_VENV)) --no-deps -r $(CVODE_REQ)
	$(CVODE_VENV)/bin/python -m pip check
	touch $@

bench: $(VENV)/.installed $(CVODE_VENV)/.installed
	$(BIN)/python benchmarks/bench_paper_runs.py --cvode-python $(CVODE_VENV)/bin/python

# The DEM reference dataset (validation/dem/): each config is run in LAMMPS into
# $(DEM_OUT)/NAME (dumps stay there), its input, run.json, plate table and log summary
# are recorded in validation/dem/NAME, then coarse-grained and compared with the
# continuum model; then the atlas report of every recorded run with energy.txt
# (validation/dem/atlas_report; skipped while no recorded run has one) and the closures
# fitted to each compared atlas run against those measured from its grains
# (validation/dem/atlas_closures). A run that finished (DEM_OUT/NAME/DONE) is not run again.
# Every config is run, the atlas's ten (validation/dem/atlas_*.toml) included: about 28
# CPU hours for those (validation/dem/README.md); DEM_CONFIGS="..." runs a selection.
DEM_OUT ?= dem-runs
DEM_CONFIGS ?= $(wildcard validation/dem/*.toml)

dem: $(VENV)/.installed-dem
	@set -e; for cfg in $(DEM_CONFIGS); do \
	  name=$$(basename $$cfg .toml); run=$(DEM_OUT)/$$name; rec=validation/dem/$$name; \
	  $(BIN)/segen dem $$cfg -o $$run --record $$rec; \
	  $(BIN)/segen coarse-grain $$run/dumps/particles.dump -o $$rec/fields.nc; \
	  $(BIN)/segen dem-compare $$run -o $$rec; \
	done
	$(BIN)/python validation/dem/calibration.py validation/dem --exclude 'atlas_*' \
	  -o validation/dem/calibration
	@if ls validation/dem/*/energy.txt >/dev/null 2>&1; then \
	  $(BIN)/segen dem-atlas validation/dem -o validation/dem/atlas_report; \
	else echo "dem-atlas: no recorded run with energy.txt yet"; fi
	@if ls validation/dem/atlas_*/compare.json >/dev/null 2>&1; then \
	  $(BIN)/python validation/dem/atlas_closures.py validation/dem -o validation/dem/atlas_closures; \
	else echo "atlas_closures: no compared atlas run yet"; fi

# The same suite in a throwaway environment with the newest release of every dependency
# (not part of CI): a release that breaks segen is found here, on purpose, before a user
# finds it. Its numba cache and compiled twins stay inside that environment.
LATEST := .venv-latest
SUITE = $(1)/bin/ruff check src tests benchmarks && $(1)/bin/mypy src && \
	$(1)/bin/mkdocs build --quiet --strict --site-dir $(1)/site && \
	$(1)/bin/python -m pytest -q -p no:cacheprovider $(PYTEST_PARALLEL)

test-latest:
	rm -rf $(LATEST)
	$(PY) -m venv $(LATEST)
	$(call PIP,$(LATEST)) --upgrade pip
	$(call PIP,$(LATEST)) --upgrade -e '.[test,dem]'
	-$(LATEST)/bin/python $(LOCK)/versions.py check $(LOCK)/test.txt
	export NUMBA_CACHE_DIR=$(CURDIR)/$(LATEST)/numba-cache \
	  MYPY_CACHE_DIR=$(LATEST)/mypy-cache RUFF_CACHE_DIR=$(LATEST)/ruff-cache; \
	  $(LATEST)/bin/segen compile && $(call SUITE,$(LATEST))

# The same suite at the lower bound of every range in pyproject.toml (the oldest versions
# the ranges promise; lock/versions.py lowest), to keep those bounds true.
OLDEST := .venv-oldest

test-oldest:
	rm -rf $(OLDEST)
	$(PY) -m venv $(OLDEST)
	$(call PIP,$(OLDEST)) -r $(LOCK)/pip.txt
	$(PY) $(LOCK)/versions.py lowest > $(OLDEST)/lowest.txt
	$(call PIP,$(OLDEST)) -c $(OLDEST)/lowest.txt -e '.[test,dem]'
	# the tests only: mypy's verdict depends on numpy's type stubs, so the type check is
	# that of the locked numpy (make test), not of the oldest
	export NUMBA_CACHE_DIR=$(CURDIR)/$(OLDEST)/numba-cache; \
	  $(OLDEST)/bin/segen compile && $(OLDEST)/bin/python -m pytest -q -p no:cacheprovider $(PYTEST_PARALLEL)

# Refresh the lock (one command; only after `make test-latest` passed): the newest
# versions that satisfy pyproject.toml, the same in all three files (run.txt and dem.txt
# are constrained by test.txt), and the newest pip.
LOCKENV := .venv-lock
COMPILE = $(LOCKENV)/bin/pip-compile --quiet --strip-extras --allow-unsafe --all-build-deps \
	--no-emit-index-url --no-emit-find-links --upgrade

lock:
	test -x $(LOCKENV)/bin/pip-compile || { $(PY) -m venv $(LOCKENV) && \
	  $(call PIP,$(LOCKENV)) --upgrade pip 'pip-tools==7.7.0'; }
	$(COMPILE) --extra test --extra dem -o $(LOCK)/test.txt pyproject.toml
	$(COMPILE) -c $(LOCK)/test.txt -o $(LOCK)/run.txt pyproject.toml
	$(COMPILE) -c $(LOCK)/test.txt --extra dem -o $(LOCK)/dem.txt pyproject.toml
	$(LOCKENV)/bin/python -c 'import pip; print(f"pip=={pip.__version__}")' > $(LOCK)/pip.txt

clean:
	rm -rf $(VENV) $(LATEST) $(OLDEST) $(LOCKENV) $(CVODE_VENV) results .pytest_cache .mypy_cache .ruff_cache
