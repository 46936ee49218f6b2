# make run    install what is missing, then compute the phase diagram (paper Fig. 3)
# make test   install what is missing, then run the tests, serial and under mpirun -n 2
# make bench  benchmarks, printing their figures
# make figures  the plots of docs/results.md
#
# Everything runs on Debian's /usr/bin/python3 through a venv that sees Debian's packages
# (dolfinx, PETSc, SLEPc, MPI come from apt, never from pip).

SHELL := /bin/bash
SYSTEM_PYTHON := /usr/bin/python3
VENV := .venv
PYTHON := $(VENV)/bin/python
MPIRUN := mpirun --allow-run-as-root --oversubscribe
DEBIAN_PACKAGES := python3-dolfinx-real python3-petsc4py-real python3-slepc4py-real python3-mpi4py \
	python3-matplotlib python3-scipy python3-mpmath python3-pytest python3-venv python3-pip \
	python3-setuptools python3-wheel openmpi-bin
INSTALLED := $(VENV)/.installed
OUT := results

.PHONY: run test test-serial test-mpi bench figures deps clean
.DEFAULT_GOAL := run

deps:
	@missing=""; for package in $(DEBIAN_PACKAGES); do \
	  dpkg-query -W -f='$${Status}' $$package 2>/dev/null | grep -q "install ok installed" || missing="$$missing $$package"; \
	done; \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages:$$missing"; \
	  if [ "$$(id -u)" -ne 0 ]; then sudo=sudo; else sudo=; fi; \
	  $$sudo apt-get update && DEBIAN_FRONTEND=noninteractive $$sudo apt-get install -y --no-install-recommends $$missing; \
	fi

$(INSTALLED): pyproject.toml | deps
	@[ -x $(PYTHON) ] || { echo "creating $(VENV) from $(SYSTEM_PYTHON) (with Debian's packages)"; \
	  $(SYSTEM_PYTHON) -m venv --system-site-packages $(VENV); }
	@echo "installing granular-bif into $(VENV) (editable)"
	@$(PYTHON) -m pip install --quiet --no-build-isolation --no-deps --no-index -e .
	@touch $@

run: deps $(INSTALLED)
	$(VENV)/bin/granular-bif phase-diagram --preset fig3 --out $(OUT)/phase-diagram
	@echo "phase diagram: $(OUT)/phase-diagram/phase-diagram.png (and .pdf), data in $(OUT)/phase-diagram/phase-diagram.json"

test: test-serial test-mpi

test-serial: deps $(INSTALLED)
	$(PYTHON) -m pytest -p no:cacheprovider --color=no tests

# Collective tests on two ranks; rank 1 runs the same tests silently (any failure still fails
# the run). Each rank gets its own pytest temporary folder so that neither cleans the other's.
PYTEST_RANK := $(PYTHON) -m pytest -p no:cacheprovider --color=no -m mpi --basetemp="$$(mktemp -d)" tests
test-mpi: deps $(INSTALLED)
	$(MPIRUN) -n 2 bash -c 'if [ "$$OMPI_COMM_WORLD_RANK" = 0 ]; then exec $(PYTEST_RANK); else exec $(PYTEST_RANK) -q > /dev/null; fi'

bench: deps $(INSTALLED)
	$(PYTHON) -m studies.bench_homogeneous
	$(PYTHON) -m studies.bench_phase_diagram
	$(PYTHON) -m studies.bench_continuation
	$(PYTHON) -m studies.bench_switching

# The plots shown in docs/results.md.
figures: deps $(INSTALLED)
	$(PYTHON) -m studies.fig1 --out docs/figures
	$(PYTHON) -m studies.fig2 --out docs/figures
	$(PYTHON) -m studies.phase_diagram --out docs/figures
	rm -f docs/figures/*.json docs/figures/*.pdf

clean:
	rm -rf $(VENV) $(OUT) *.egg-info
