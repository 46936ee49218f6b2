# make run    install what is missing, then compute the phase diagram (paper Fig. 3)
# make test   install what is missing, then run the tests, serial and under mpirun -n 2
# make bench  benchmarks, printing their figures
# make figures  the plots of docs/results.md
# make docs  the documentation site in build/docs/html (warnings are errors), and its doctests
# make test-trixie  the same tests in a Debian 13 chroot (dolfinx 0.9), serial and under mpirun -n 2,
#                   then compare-legs; the chroot is built once per package list, in /var/cache/granular-bif
# make compare-legs  the Bratu fold, the spinodal and a binodal on both legs, agreeing to 1e-12
# make run-trixie   make run on both legs, the two phase diagrams compared
# make test-sid     the same tests in a Debian unstable chroot (dolfinx 0.11), serial and under mpirun -n 2;
#                   skipped, with one line saying so, on a day when sid's packages cannot be installed
#
# Everything runs on Debian's /usr/bin/python3 through a venv that sees Debian's packages
# (dolfinx, PETSc, SLEPc, MPI come from apt, never from pip).

SHELL := /bin/bash
SYSTEM_PYTHON := /usr/bin/python3
VENV := .venv
PYTHON := $(VENV)/bin/python
MPIRUN := mpirun --allow-run-as-root --oversubscribe
# libopenblas0-serial: without it (apt's --no-install-recommends) the BLAS under MUMPS's dense fronts
# is the reference one, and the numeric factorisation of the D = 160 P2 quarter-disk's bordered
# matrix (94,047 unknowns) takes 0.76 s against 0.26 s. Serial: the ranks and the test workers are the
# parallelism (the threaded build factorised no faster, 0.26 s).
DEBIAN_PACKAGES := python3-dolfinx-real python3-petsc4py-real python3-slepc4py-real python3-mpi4py \
	python3-matplotlib python3-scipy python3-mpmath python3-pytest python3-pytest-xdist python3-venv python3-pip \
	python3-setuptools python3-wheel python3-hypothesis python3-gmsh openmpi-bin libopenblas0-serial \
	python3-sphinx python3-myst-parser
INSTALLED := $(VENV)/.installed
OUT := results

.PHONY: run test test-serial test-mpi test-trixie test-sid compare-legs run-trixie bench figures docs deps clean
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

# One worker per core (pytest-xdist); tests sharing an expensive fixture stay on one worker
# (tests/conftest.py), the others go one at a time to whichever worker is free. The 15 slowest
# are listed at the end: the suite has a time budget.
test-serial: deps $(INSTALLED)
	$(PYTHON) -m pytest -p no:cacheprovider --color=no -n auto --dist loadgroup --durations=15 tests

# Collective tests on two ranks; rank 1 runs the same tests silently (any failure still fails
# the run). Each rank gets its own pytest temporary folder so that neither cleans the other's.
PYTEST_RANK := $(PYTHON) -m pytest -p no:cacheprovider --color=no -m mpi --basetemp="$$(mktemp -d)" tests
test-mpi: deps $(INSTALLED)
	$(MPIRUN) -n 2 bash -c 'if [ "$$OMPI_COMM_WORLD_RANK" = 0 ]; then exec $(PYTEST_RANK); else exec $(PYTEST_RANK) -q > /dev/null; fi'

# The Debian 13 and unstable legs: .ci/chroot builds (or reuses) the suite's chroot for this
# package list, copies the clone to /src in it and runs the command there; the chroot's venv is
# /opt/venv, never ours.
TRIXIE := DEBIAN_PACKAGES="$(DEBIAN_PACKAGES)" .ci/chroot trixie
SID := DEBIAN_PACKAGES="$(DEBIAN_PACKAGES)" .ci/chroot sid
TRIXIE_VENV := make -s VENV=/opt/venv /opt/venv/.installed >&2 &&
LEGS := $(OUT)/legs
test-trixie:
	$(TRIXIE) make VENV=/opt/venv test
	@$(MAKE) --no-print-directory compare-legs

test-sid:
	$(SID) make VENV=/opt/venv test

# The Bratu fold, the spinodal and a binodal, printed by both legs; they must agree to 1e-12.
compare-legs: deps $(INSTALLED)
	@mkdir -p $(LEGS)
	set -o pipefail; $(PYTHON) -m studies.compare_legs | tee $(LEGS)/debian12.json
	set -o pipefail; $(TRIXIE) bash -c '$(TRIXIE_VENV) /opt/venv/bin/python -m studies.compare_legs' | tee $(LEGS)/debian13.json
	$(PYTHON) -m studies.compare_legs $(LEGS)/debian12.json $(LEGS)/debian13.json

# make run on both legs, and the two phase diagrams compared number by number. Not to 1e-12:
# where eps_gas ~ 1e-12 or p ~ 1e-9 (the ends of the curves) the values are ill-conditioned, and
# last-bit differences between the two releases' libm, numpy and scipy show (measured: 8 of 1537
# numbers differ by more than 1e-12 relative, the largest by 1.9e-10).
run-trixie: run
	@mkdir -p $(OUT)/trixie
	$(TRIXIE) bash -c 'make VENV=/opt/venv run >&2 && cat results/phase-diagram/phase-diagram.json' \
	  > $(OUT)/trixie/phase-diagram.json
	$(PYTHON) -m studies.compare_legs --tolerance 1e-9 $(OUT)/phase-diagram/phase-diagram.json \
	  $(OUT)/trixie/phase-diagram.json

bench: deps $(INSTALLED)
	$(PYTHON) -m studies.bench_homogeneous
	$(PYTHON) -m studies.bench_phase_diagram
	$(PYTHON) -m studies.bench_continuation
	$(PYTHON) -m studies.bench_spatial
	$(PYTHON) -m studies.bench_assembly
	$(PYTHON) -m studies.bench_bordered
	$(PYTHON) -m studies.bench_switching
	$(PYTHON) -m studies.bench_scaling
	$(MPIRUN) -n 2 $(PYTHON) -m studies.bench_parts
	$(PYTHON) -m studies.bench_newton_baseline
	$(PYTHON) -m studies.bench_diagram

# The plots shown in docs/results.md.
figures: deps $(INSTALLED)
	$(PYTHON) -m studies.fig1 --out docs/figures
	$(PYTHON) -m studies.fig2 --out docs/figures
	$(PYTHON) -m studies.phase_diagram --out docs/figures
	rm -f docs/figures/*.json docs/figures/*.pdf

# The site: sources are docs/ (its Markdown pages as they are), configuration and the site's own
# pages in docs/site. Warnings are errors; -b doctest runs the how-to's code blocks.
DOCS_BUILD := build/docs
SPHINX := $(PYTHON) -m sphinx -W --keep-going -c docs/site
docs: deps $(INSTALLED)
	$(SPHINX) -b html docs $(DOCS_BUILD)/html
	$(SPHINX) -b doctest docs $(DOCS_BUILD)/doctest
	@echo "documentation: $(DOCS_BUILD)/html/index.html"

clean:
	rm -rf $(VENV) $(OUT) *.egg-info
