"""Hard cases of the spatial problem: a box of 1e4 diameters next to the bulk spinodal, and fronts
too thin for the mesh (a stop that says up to which f the mesh resolves the run and how many
cells the rest needs, not branch points of the mesh)."""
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


def test_fronts_too_thin_for_the_mesh_stop_where_the_mesh_stops_resolving_and_the_resolved_modes_stay_right():
    args = ["--sigma", "1e-3", "--length", "20", "--cells", "80", "--f-start", "0.8"]
    done = subprocess.run([sys.executable, "-m", "bifurcation", "branches", *args, "--f-stop", "0.82"], cwd=ROOT,
                          env=run_env(), capture_output=True, text=True, timeout=600)
    assert done.returncode == 3
    (line,) = done.stderr.strip().splitlines()
    assert "needs --cells" in line
    limit = float(line.split("--f-stop ")[1].split(")")[0])
    assert 0.8 < limit < 0.82
    data, _ = _branches(*args, "--f-stop", f"{limit - 1e-6:.8f}", "--no-switch")
    assert data["resolution"]["cells_per_wavelength"] >= 10
    first = data["bifurcations"][0]  # the longest mode is resolved: its branch point is right
    assert first["mode"] == "cos(1 pi x/L)" and abs(first["f"] - first["f_analytic"]) < 1e-5


def test_cluster_core_below_1e_minus_100_decays_as_the_close_packing_limit_says():
    # L = 200 to f = 0.97: the cluster at the wall grows to ~180 diameters and zeta - 1 at its
    # core falls below 1e-100, exact and positive. Inside it eps ~ exp(-x/ell) with, from the
    # equation near zeta = 1 (F ~ F0 eps^-1/2, Phi ~ Phi0 eps^1/2 at P*), ell = sqrt(F0 / (2 Phi0));
    # the cluster's width grows by L/(1 - f_gas) per unit f, so d ln(eps_min)/df = -L/((1 - f_gas) ell).
    import numpy as np

    from forms import closures as cl
    from forms.area_rule import binodal
    from forms.parameters import preset

    L = 200.0
    data, _ = _branches("--length", str(L), "--cells", "400", "--f-start", "0.66", "--f-stop", "0.815",
                        "--switch-stop", "0.97", "--quiet")
    params = preset("fig3")
    coexistence = binodal(params, params.gamma)
    P, f_gas = float(coexistence.P[0]), float(coexistence.f_gas[0])
    k = cl.Coefficients.from_parameters(params, params.gamma)
    eps = 1e-60
    ell = np.sqrt(cl.flux_coefficient(eps, P, k) * np.sqrt(eps) / (2 * cl.source(eps, P, k) / np.sqrt(eps)))
    for branch in data["branches"]:
        f, eps_min, unstable = (np.array(branch[key], dtype=float) for key in ("f", "eps_min", "n_unstable"))
        assert 0 < eps_min.min() < 1e-100 and np.all(np.isfinite(eps_min))
        wide = (f > 0.85) & (unstable == 0)
        slope, offset = np.polyfit(f[wide], np.log(eps_min[wide]), 1)
        assert np.abs(np.log(eps_min[wide]) - (slope * f[wide] + offset)).max() < 1e-4 * np.ptp(np.log(eps_min[wide]))
        assert abs(slope / (-L / ((1 - f_gas) * ell)) - 1) < 1e-3
