"""The PETSc options of `branches` reach the solvers they name, and none is left unread."""
import json
import subprocess
import sys
from pathlib import Path

from conftest import run_env

RUN = ["branches", "--dim", "1", "--length", "40", "--cells", "160", "--f-start", "0.8", "--f-stop", "0.83",
       "--switch-stop", "0.85", "--max-steps", "40", "--json", "--quiet"]


def _branches(*options):
    return subprocess.run([str(Path(sys.executable).parent / "granular-bif"), *RUN, *options],
                          capture_output=True, text=True, env=run_env(), timeout=300)


def test_corrector_and_eigen_options_are_read_and_take_effect():
    run = _branches("-bif_eps_eps_nev", "4", "-bif_eps_st_ksp_type", "preonly",
                    "-bif_corrector_pc_factor_mat_solver_type", "mumps", "-bif_corrector_mat_mumps_cntl_1", "0.1")
    assert run.returncode == 0, run.stderr
    assert "was not used" not in run.stderr
    data = json.loads(run.stdout)
    assert {len(values) for values in data["homogeneous"]["eigenvalues"]} == {4}  # the default is 6
    assert data["bifurcations"] and data["branches"]  # switched onto, with the same options


def test_a_corrector_option_reaches_the_corrector():
    # one unpreconditioned GMRES iteration cannot solve the bordered system: the first point fails
    run = _branches("-bif_corrector_ksp_type", "gmres", "-bif_corrector_pc_type", "none", "-bif_corrector_ksp_max_it", "1")
    assert run.returncode == 3
    (line,) = run.stderr.strip().splitlines()
    assert "first point" in line and "KSP reason" in line
