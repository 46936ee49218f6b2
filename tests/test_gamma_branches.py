"""`branches --param gamma`: the homogeneous branch continued in Gamma at fixed f on the mesh. Its
branch points against the dispersion relation (F k^2 + dPhi/dzeta = 0, k = n pi/L, 0D closures,
solved for Gamma by brentq here), the switched branch's fold in Gamma against the fold curve of
`forms.finite_size` (a second method: the minimally augmented system continued in Gamma, read at
the fold's Gamma), the resolution stop near Gamma_1, and the same branch points under MPI."""
import json
import math
import subprocess
import sys

import numpy as np
import pytest
from mpi4py import MPI
from scipy.optimize import brentq

from forms.branches import BranchesSettings, branches, to_json
from forms.finite_size import FiniteSizeSettings, finite_size_diagram
from forms.parameters import preset
from forms.spatial import Domain, marginal_k2

PARAMS = preset("fig3")
LENGTH, FILLING = 50.0, 0.85
DOMAIN = Domain(1, "interval", LENGTH, None, 100, 2)


def _analytic_gamma(n: int, f: float = FILLING) -> float:
    k2 = (n * math.pi / LENGTH) ** 2
    return brentq(lambda g: float(marginal_k2(PARAMS, f, g)) - k2, 0.85, 1.1, xtol=1e-14)


@pytest.fixture(scope="module")
def run():
    # from the stable gas at Gamma = 1 down past the second mode's branch point (0.9233); the
    # cluster branch switched at the first is followed up to Gamma = 1, beyond its fold (~0.989)
    settings = BranchesSettings(param="gamma", f=FILLING, gamma_start=1.0, gamma_stop=0.92, step=0.02)
    return branches(PARAMS, DOMAIN, settings, comm=MPI.COMM_SELF)


def test_branch_points_in_gamma_are_the_dispersion_relations(run):
    first, second = run.branch_points[:2]
    for n, point in ((1, first), (2, second)):
        assert (point.kind, point.mode, point.multiplicity) == ("pitchfork", f"cos({n} pi x/L)", 1)
        assert (point.n_unstable_before, point.n_unstable_after) == (n - 1, n)
        assert point.f == FILLING
        assert abs(point.gamma - _analytic_gamma(n)) < 1e-8
        assert abs(point.gamma_analytic - _analytic_gamma(n)) < 1e-12  # the reported reference is that root
        assert point.parameter_error < 1e-9
    # the homogeneous gas is stable above the first branch point and the count steps at each
    counts = {p.gamma: p.n_unstable for p in run.homogeneous}
    assert all(count == (g < first.gamma) + (g < second.gamma) for g, count in counts.items())
    assert all(p.f == FILLING for p in run.homogeneous)


def test_switched_fold_in_gamma_is_the_fold_curves_point_at_this_filling(run):
    assert run.folds, "the cluster branch should turn at a fold in Gamma"
    gamma = run.folds[0].gamma
    assert run.branch_points[0].gamma < gamma < 1.0  # subcritical: the cluster exists where the gas is stable
    # the fold curve f(Gamma) of the same mesh, read at the fold's Gamma, is this run's f
    curve = FiniteSizeSettings(gamma_min=gamma - 0.01, gamma_max=gamma + 0.01, points=3, spinodal=False,
                               resolution_check=False)
    diagram = finite_size_diagram(PARAMS, DOMAIN, curve, comm=MPI.COMM_SELF)
    assert abs(diagram.binodal["gamma"][1] - gamma) < 1e-9
    assert abs(diagram.binodal["f"][1] - FILLING) < 1e-8
    # the bulk's fold in Gamma (the area rule's gas at this f) lies beyond the box's: a cluster needs room
    assert run.binodal["gamma"] > gamma and abs(run.binodal["f_gas"] - FILLING) < 1e-12


def test_json_of_a_run_in_gamma(run):
    data = to_json(run)
    assert data["param"] == "gamma"
    assert data["homogeneous"]["gamma"][0] == 1.0 and set(data["homogeneous"]["f"]) == {FILLING}
    folds = [b for b in data["bifurcations"] if b["kind"] == "fold"]
    assert folds and all("gamma" in fold for fold in folds)
    followed = [b for b in data["branches"] if "f" in b]
    assert followed and all(len(b["gamma"]) == len(b["p"]) for b in followed)
    assert data["resolution"]["gamma"] >= 0.92


def _granular_bif(*args):
    from conftest import run_env

    return subprocess.run([sys.executable, "-m", "bifurcation", "branches", *args], capture_output=True, text=True,
                          env=run_env(), timeout=600)


def test_near_gamma1_the_mesh_limit_is_stated_in_one_line():
    # the unstable band reaches wavelengths of 0.05 by Gamma = 0.601: exit 3 before any solve,
    # naming the Gamma where the mesh stops resolving it, which is where the dispersion relation's
    # shortest marginal wavelength is 10 cells
    done = _granular_bif("--param", "gamma", "--f", "0.85", "--gamma-start", "0.7", "--gamma-stop", "0.601",
                         "--length", "50", "--cells", "200")
    assert done.returncode == 3, done.stderr
    (line,) = done.stderr.strip().splitlines()
    assert "needs --cells" in line and "nan" not in line.lower()
    limit = float(line.split("--gamma-stop ")[1].split(")")[0])
    k = 2 * math.pi / (10 * LENGTH / 200)
    assert 0.601 < limit < 0.7 and abs(float(marginal_k2(PARAMS, 0.85, limit)) / k**2 - 1) < 1e-8


@pytest.mark.parametrize("args, option", [(["--gamma-stop", "0.6"], "--gamma-stop"), (["--f", "1.5"], "--f"),
                                          (["--gamma-start", "0.9", "--gamma-stop", "0.9"], "--gamma-start"),
                                          (["--switch-low", "0.5"], "--switch-low")])
def test_bad_input_in_gamma_exits_2_with_one_line(args, option):
    done = _granular_bif("--param", "gamma", *args)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1 and option in lines[0], done.stderr


def test_command_in_gamma_writes_its_json_and_figures(tmp_path):
    done = _granular_bif("--param", "gamma", "--f", "0.85", "--gamma-start", "0.96", "--gamma-stop", "0.925",
                         "--length", "50", "--cells", "100", "--degree", "2", "--no-switch", "--out", str(tmp_path))
    assert done.returncode == 0, done.stderr
    data = json.loads((tmp_path / "branches.json").read_text())
    (first,) = data["bifurcations"]
    assert abs(first["gamma"] - _analytic_gamma(1)) < 1e-8 and first["f"] == 0.85
    assert "Gamma = " in done.stdout and "at f = 0.85" in done.stdout
    for name in ("branches.png", "eigenvalues.png", "modes.png", "homogeneous.xdmf"):
        assert (tmp_path / name).stat().st_size > 0


@pytest.mark.mpi
def test_branch_points_in_gamma_distributed_equal_serial(several_ranks):
    settings = BranchesSettings(param="gamma", f=FILLING, gamma_start=0.945, gamma_stop=0.92, switch=False)
    domain = Domain(1, "interval", LENGTH, None, 50, 1)
    distributed = branches(PARAMS, domain, settings, comm=MPI.COMM_WORLD)
    serial = branches(PARAMS, domain, settings, comm=MPI.COMM_SELF)
    a = np.array([b.gamma for b in distributed.branch_points])
    b = np.array([b.gamma for b in serial.branch_points])
    assert len(a) == len(b) == 2
    difference = MPI.COMM_WORLD.allreduce(float(np.max(np.abs(a - b))), op=MPI.MAX)
    assert difference < 1e-10
