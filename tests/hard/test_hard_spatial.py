"""Hard cases of the spatial problem: a box of 1e4 diameters next to the bulk spinodal, and fronts
too thin for the mesh (a warning that says how many cells resolve them, not a wrong answer)."""
import json
import subprocess
import sys

from conftest import ROOT, run_env


def _branches(*args):
    command = [sys.executable, "-m", "bifurcation", "branches", "--json", *args]
    done = subprocess.run(command, cwd=ROOT, env=run_env(), capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout), done.stderr


def test_box_of_1e4_diameters_next_to_the_bulk_spinodal():
    # The first mode turns unstable 8e-8 beyond the bulk spinodal, where J's uniform mode is
    # singular and the low eigenvalues are ~1e-6: the branch point still lands on the dispersion relation.
    data, _ = _branches("--length", "1e4", "--cells", "4000", "--f-start", "0.8097929", "--f-stop", "0.8097932", "--quiet",
                        "--no-switch")
    first = data["bifurcations"][0]
    assert (first["kind"], first["mode"], first["multiplicity"]) == ("pitchfork", "cos(1 pi x/L)", 1)
    assert abs(first["f"] - first["f_analytic"]) < 1e-10 and first["parameter_error"] < 1e-10


def test_fronts_too_thin_for_the_mesh_give_a_warning_and_the_resolved_modes_stay_right():
    data, stderr = _branches("--sigma", "1e-3", "--length", "20", "--cells", "80", "--f-start", "0.8",
                             "--f-stop", "0.82")
    warning = [line for line in stderr.splitlines() if "too coarse" in line]
    assert len(warning) == 1 and "cells per wavelength" in warning[0]
    assert data["resolution"]["cells_per_wavelength"] < 10
    first = data["bifurcations"][0]  # the longest mode is resolved: its branch point is right
    assert first["mode"] == "cos(1 pi x/L)" and abs(first["f"] - first["f_analytic"]) < 1e-5
