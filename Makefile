# Gossamer: two commands do everything on a fresh Debian 12 machine.
#   make run    set up (if needed) and run the Morley-chamber validation case
#   make test   set up (if needed) and run the whole test suite
#
# Set-up steps are stamped in .venv/ so a second call is fast. PETSc is built
# once from source by pip (PyPI `petsc`); pip caches the wheel, so a new
# virtual environment on the same machine installs it in seconds.

SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
SYSTEM_PACKAGES := build-essential pkg-config libopenblas-dev liblapack-dev \
                   libopenmpi-dev openmpi-bin
# Only the tests need these: ParaView's pvbatch opens a run headless under Xvfb.
TEST_SYSTEM_PACKAGES := paraview python3-paraview xvfb xauth
# Build PETSc without Fortran, X or debugging, on both cores.
export PETSC_CONFIGURE_OPTIONS ?= --with-fc=0 --with-x=0 --with-debugging=0 \
    --with-make-np=2
# OpenMPI refuses root unless told; these machines have 2 cores.
export OMPI_ALLOW_RUN_AS_ROOT := 1
export OMPI_ALLOW_RUN_AS_ROOT_CONFIRM := 1
export OMPI_MCA_rmaps_base_oversubscribe := 1
export PRTE_MCA_rmaps_default_mapping_policy := :oversubscribe
export PYVISTA_OFF_SCREEN := true

RUN_CASE ?= cases/paper/morley_chamber.toml
RUN_OUT ?= runs/morley_chamber

.PHONY: run test setup system clean-venv

run: setup
	$(VENV)/bin/gossamer run $(RUN_CASE) --out $(RUN_OUT)

test: setup $(VENV)/.stamp-test-system
	$(PY) -m pytest

setup: $(VENV)/.stamp-project

system: $(VENV)/.stamp-system

# Install the Debian packages of $(1) that are missing.
define apt_install
	@missing=""; for p in $(1); do \
	  dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "install ok installed" || missing="$$missing $$p"; \
	done; \
	if [ -n "$$missing" ]; then \
	  echo "installing system packages:$$missing"; \
	  export DEBIAN_FRONTEND=noninteractive; \
	  apt-get update -qq && apt-get install -y -qq --no-install-recommends $$missing; \
	fi
endef

$(VENV)/.stamp-system:
	$(call apt_install,$(SYSTEM_PACKAGES))
	@[ -x $(PY) ] || $(PYTHON) -m venv $(VENV)
	@touch $@

$(VENV)/.stamp-test-system: $(VENV)/.stamp-system
	$(call apt_install,$(TEST_SYSTEM_PACKAGES))
	@touch $@

$(VENV)/.stamp-petsc: $(VENV)/.stamp-system
	$(PY) -m pip install -q --upgrade pip setuptools wheel
	$(PY) -m pip install -q "numpy>=1.26" "cython>=3"
	@echo "building PETSc/petsc4py if not cached (first time: about 30 minutes on 2 cores)"
	$(PY) -m pip install "petsc==3.26.*" "petsc4py==3.26.*"
	@touch $@

$(VENV)/.stamp-project: $(VENV)/.stamp-petsc pyproject.toml
	$(PY) -m pip install -q -e ".[test]"
	@touch $@

clean-venv:
	rm -rf $(VENV)
