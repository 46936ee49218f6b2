"""The machine's resources the toolkit reports: the BLAS under every direct factorisation."""
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from conftest import run_env

MULTIARCH = Path("/usr/lib") / (sysconfig.get_config_var("MULTIARCH") or "")
REFERENCE = (MULTIARCH / "blas", MULTIARCH / "lapack")  # Debian's reference BLAS and LAPACK


def test_the_blas_in_use_is_openblas():
    # MUMPS factorises some 3 times faster on OpenBLAS (the Makefile's libopenblas0-serial) than on
    # Debian's reference BLAS; the name comes from the process's own maps, after PETSc loaded it
    from petsc4py import PETSc  # noqa: F401

    from bifurcation.resources import blas_library

    loaded = blas_library()
    assert loaded is not None and Path(loaded).is_file() and "openblas" in loaded, loaded


REFERENCE_INSTALLED = all((folder / name).exists() for folder, name in zip(REFERENCE, ("libblas.so.3", "liblapack.so.3")))


@pytest.mark.skipif(not REFERENCE_INSTALLED, reason="Debian's reference BLAS is not installed beside OpenBLAS")
def test_a_process_on_the_reference_blas_names_that_one():
    code = "from petsc4py import PETSc; from bifurcation.resources import blas_library; print(blas_library())"
    child = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                           env={**run_env(), "LD_LIBRARY_PATH": ":".join(str(folder) for folder in REFERENCE)})
    assert child.returncode == 0 and Path(child.stdout.strip()).parent == REFERENCE[0], (child.stdout, child.stderr)
