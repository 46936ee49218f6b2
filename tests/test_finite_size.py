"""The finite-size phase diagram of the interval (forms.finite_size): the branch-point curve against
the dispersion relation of the 0D closures, the fold curve against folds located on one-parameter
branches, the fold's convergence rate under refinement, and the same curves under MPI."""
import math
from dataclasses import replace

import numpy as np
import pytest
from mpi4py import MPI

from bifurcation.continuation import ContinuationSettings
from bifurcation.errors import InputError
from forms import phase_separated as ps
from forms.finite_size import FiniteSizeSettings, finite_size_diagram, first_pitchfork
from forms.homogeneous import spinodal
from forms.parameters import preset
from forms.spatial import Domain, finite_size_spinodal, spatial_model

PARAMS = preset("fig3")
LENGTH = 50.0


def _interval(cells, degree):
    return Domain(1, "interval", LENGTH, None, cells, degree)


def test_branch_point_curve_is_the_dispersion_relations_spinodal():
    # The first branch point of the homogeneous branch, continued in Gamma by Moore's system,
    # against F k^2 + dPhi/dzeta = 0 at k = pi/L from the 0D closures (brentq), at five Gamma.
    # P2 on h = 1: the discrete k^2 is pi^2/L^2 to ~1e-11, the homogeneous state exact.
    settings = FiniteSizeSettings(gamma_min=0.7, gamma_max=1.1, points=5, binodal=False, resolution_check=False)
    diagram = finite_size_diagram(PARAMS, _interval(50, 2), settings)
    gamma, f = np.array(diagram.spinodal["gamma"]), np.array(diagram.spinodal["f"])
    assert np.max(np.abs(gamma - np.linspace(0.7, 1.1, 5))) < 1e-9
    reference = np.array([finite_size_spinodal(PARAMS, math.pi / LENGTH, g) for g in gamma])
    assert np.max(np.abs(f - reference)) < 1e-8
    assert np.all(f > np.array(diagram.bulk["spinodal"]))  # the box delays the instability
    assert not diagram.binodal


def _one_parameter_fold(domain, gamma):
    """The first fold of the cluster branch switched at the first branch point, at fixed gamma."""
    start = float(spinodal(PARAMS, gamma).f[0]) - 0.005
    model = spatial_model(PARAMS, domain, start, gamma)
    point = first_pitchfork(model, start)
    (branch,) = ps.follow(model, point, (0.5 * start, point.value + 0.01), stability=False, directions=(0,),
                          switch_settings=ps.SWITCH.__class__(**{**ps.SWITCH.__dict__, "signs": (1,)}))
    return branch.folds[0]["f"]


def test_fold_curve_meets_the_folds_of_one_parameter_branches():
    domain = _interval(100, 2)
    settings = FiniteSizeSettings(gamma_min=0.8, gamma_max=1.0, points=3, spinodal=False, resolution_check=False)
    diagram = finite_size_diagram(PARAMS, domain, settings)
    gamma, f = diagram.binodal["gamma"], diagram.binodal["f"]
    for g, value in zip(gamma, f):
        assert abs(value - _one_parameter_fold(domain, g)) < 1e-8
    # the box's fold lies above the bulk binodal (a cluster needs room) and below its spinodal
    assert np.all(np.array(f) > np.array(diagram.bulk["binodal"]))
    assert np.all(np.array(f) < np.array(diagram.bulk["spinodal"]))


@pytest.mark.parametrize("degree, cells, order", [(1, (100, 200, 400), 2.0), (2, (50, 100, 200), 4.0)])
def test_fold_curve_converges_at_the_elements_rate(degree, cells, order):
    # the fold on the curve at Gamma = 0.9 (an event of the continuation from Gamma = 0.9 + 0.005)
    settings = FiniteSizeSettings(gamma_min=0.89, gamma_max=0.91, points=3, spinodal=False, resolution_check=False)
    folds = [finite_size_diagram(PARAMS, _interval(n, degree), settings).binodal["f"][1] for n in cells]
    rate = math.log2((folds[0] - folds[1]) / (folds[1] - folds[2]))
    assert abs(rate - order) < 0.1


@pytest.mark.mpi
def test_curves_distributed_equal_serial(several_ranks):
    settings = FiniteSizeSettings(gamma_min=0.85, gamma_max=0.95, points=3)
    domain = _interval(100, 1)
    distributed = finite_size_diagram(PARAMS, domain, settings, comm=MPI.COMM_WORLD)
    serial = finite_size_diagram(PARAMS, domain, settings, comm=MPI.COMM_SELF)
    difference = max(np.max(np.abs(np.array(a[key]) - np.array(b[key])))
                     for a, b in ((distributed.spinodal, serial.spinodal), (distributed.binodal, serial.binodal))
                     for key in ("gamma", "f"))
    difference = max(difference, *(np.max(np.abs(np.array(distributed.resolution[name]) - serial.resolution[name]))
                                   for name in ("spinodal", "binodal")))
    assert distributed.resolution["unresolved"] == serial.resolution["unresolved"]
    difference = MPI.COMM_WORLD.allreduce(difference, op=MPI.MAX)
    assert difference < 1e-10


COUPLING = 0.5


def _pitchfork_normal_form():
    """lambda x + a x y + mu x^3 - x^5 = 0 on one DG0 cell, with the scalar unknown y and the
    constraint y - x^2 = 0 (symmetric under x -> -x): the trivial branch x = y = 0 has a pitchfork
    at lambda = 0 for every mu; on y = x^2 the bifurcation equation is lambda x + (a + mu) x^3 - x^5,
    so the pitchfork is degenerate at mu = -a, its cubic coefficient 6 (a + mu): 6 mu from F_xxx,
    6 a from the quadratic coupling through y (the second-order term A_uu[v, phi], phi = (0, 2))."""
    import ufl
    from dolfinx import fem, mesh
    from petsc4py import PETSc

    from bifurcation import _compat
    from bifurcation.problem import BifurcationProblem

    domain = mesh.create_unit_interval(MPI.COMM_SELF, 1)
    V = _compat.function_space(domain, ("DG", 0))
    x, v = fem.Function(V), ufl.TestFunction(V)
    lam, mu = fem.Constant(domain, PETSc.ScalarType(0.0)), fem.Constant(domain, PETSc.ScalarType(1.0))
    y = fem.Constant(domain, PETSc.ScalarType(0.0))
    return BifurcationProblem((lam * x + COUPLING * x * y + mu * x**3 - x**5) * v * ufl.dx, x,
                              {"lambda": lam, "mu": mu}, scalars={"y": y}, constraints=[(y - x**2) * ufl.dx],
                              functionals={"x": x * ufl.dx})


def test_branch_point_curve_and_degenerate_pitchfork_of_the_normal_form():
    from bifurcation.branch_points import BranchPoint
    from bifurcation.eigen import Mode
    from bifurcation.fold_curve import DegeneratePitchfork, branch_point_curve
    from bifurcation.newton import State

    problem = _pitchfork_normal_form()
    kernel = problem.x.copy()
    kernel.set(1.0)
    point = BranchPoint("pitchfork", 0, "lambda", 0.0, {}, 1, np.zeros(1), 0.0, 0, 1, 0,
                        [Mode(0.0, kernel, np.zeros(1))], State(problem.x.copy(), np.zeros(1), 0.0))
    settings = ContinuationSettings(step=0.05, max_step=0.1, max_steps=100, direction=-1, prefix="bif_fold_")
    curve = branch_point_curve(problem, point, "mu", (-1.0, 1.0), settings, events=[DegeneratePitchfork()])
    assert curve.stop_reason == "parameter bound" and curve.values("mu")[-1] == -1.0
    assert np.max(np.abs(curve.values("lambda"))) < 1e-12 and np.max(np.abs(curve.values("x"))) < 1e-12
    (degenerate,) = curve.events_of("degenerate_pitchfork")
    assert abs(degenerate.record["parameters"]["mu"] + COUPLING) < 1e-10


def _granular_bif(*args):
    import subprocess
    import sys

    from conftest import run_env

    return subprocess.run([sys.executable, "-m", "bifurcation", *args], capture_output=True, text=True, env=run_env(),
                          timeout=600)


@pytest.mark.parametrize("args, option", [(["--gamma-min", "0.9", "--gamma-max", "0.8"], "--gamma-max"),
                                          (["--gamma-min", "0.5"], "--gamma-min"), (["--length", "-1"], "--length"),
                                          (["--cells", "0"], "--cells"), (["--degree", "3"], "--degree"),
                                          (["--points", "2"], "--points")])
def test_command_bad_input_exits_2_with_one_line(args, option):
    run = _granular_bif("finite-size-diagram", *args)
    lines = run.stderr.strip().splitlines()
    assert run.returncode == 2 and len(lines) == 1 and option in lines[0], run.stderr
    assert "allowed" in lines[0] or "choose from" in lines[0] or "at least" in lines[0]


def test_command_json(tmp_path):
    import json

    run = _granular_bif("finite-size-diagram", "--length", "50", "--cells", "50", "--gamma-min", "0.85",
                        "--gamma-max", "0.95", "--points", "3", "--preset", "fig3", "--out", str(tmp_path))
    assert run.returncode == 0, run.stderr
    data = json.loads((tmp_path / "finite-size-diagram.json").read_text())
    assert (tmp_path / "finite-size-diagram.png").stat().st_size > 0
    assert {"spinodal", "binodal", "bulk", "codim2"} <= set(data)
    gamma = data["bulk"]["gamma"]
    assert gamma == pytest.approx([0.85, 0.9, 0.95], abs=1e-15)
    assert data["bulk"]["spinodal"] == pytest.approx([spinodal(PARAMS, g).f[0] for g in gamma], abs=1e-12)
    reference = [finite_size_spinodal(PARAMS, math.pi / 50, g) for g in data["spinodal"]["gamma"]]
    assert np.max(np.abs(np.array(data["spinodal"]["f"]) - reference)) < 1e-8
    assert np.all(np.array(data["binodal"]["f"]) > np.array(data["bulk"]["binodal"]))
    assert len(data["binodal"]["p"]) == 3 and data["codim2"] == []
    # the default resolution check: both curves again on 25 cells, every value within 1e-3
    check = data["resolution"]
    assert check["cells"] == 25 and check["unresolved"] == [] and "resolution check on 25 cells" in run.stdout
    assert all(abs(change) <= 1e-3 for change in check["spinodal"] + check["binodal"])


def test_resolution_check_lists_the_values_half_the_cells_move_and_bounds_the_others():
    # P1 folds at Gamma = 0.89, 0.9, 0.91 on L = 50 against P2 on 400 cells (within ~1e-8): on
    # 100 cells the change from 50 cells (~7e-4) bounds the true error (~2e-4, order 2) and stays
    # under 1e-3; on 50 cells the true error (~9e-4) exceeds a tolerance of 5e-4 and so does the change
    curve = FiniteSizeSettings(gamma_min=0.89, gamma_max=0.91, points=3, spinodal=False, resolution_check=False)
    reference = np.array(finite_size_diagram(PARAMS, _interval(400, 2), curve).binodal["f"])
    checked = FiniteSizeSettings(gamma_min=0.89, gamma_max=0.91, points=3, spinodal=False)
    resolved = finite_size_diagram(PARAMS, _interval(100, 1), checked)
    error = np.abs(np.array(resolved.binodal["f"]) - reference)
    assert resolved.resolution["cells"] == 50 and resolved.resolution["unresolved"] == []
    assert np.all(error < np.abs(resolved.resolution["binodal"])) and np.all(error < 1e-3)
    coarse = finite_size_diagram(PARAMS, _interval(50, 1), replace(checked, resolution_tolerance=5e-4))
    assert np.all(np.abs(np.array(coarse.binodal["f"]) - reference) > 5e-4)
    assert [(u["curve"], u["gamma"]) for u in coarse.resolution["unresolved"]] == \
        [("binodal", g) for g in coarse.gamma]
    with pytest.raises(InputError, match="--resolution-tol"):
        FiniteSizeSettings(resolution_tolerance=0.0)


# -- 2D: the rectangle's stripe is the interval's cluster extruded ---------------------------
STRIPE = FiniteSizeSettings(gamma_min=0.895, gamma_max=0.905, points=3, spinodal=False, resolution_check=False)


def test_rectangle_stripe_fold_converges_to_the_intervals_at_the_elements_rate():
    # The stripe state solves the 1D problem, so the rectangle's fold curve is the interval's of
    # the same length; P1 on the rectangle 30 x 18 (crossed triangles) against P2 on the
    # interval at 4 cells per diameter (an error ~1e-8): the difference falls like h^2.
    reference = finite_size_diagram(PARAMS, Domain(1, "interval", 30.0, None, 120, 2), STRIPE).binodal["f"][1]
    errors = [finite_size_diagram(PARAMS, Domain(2, "rectangle", 30.0, None, n, 1), STRIPE).binodal["f"][1] - reference
              for n in (15, 30)]
    rate = math.log2(errors[0] / errors[1])
    assert abs(rate - 2.0) < 0.15, errors


def test_command_on_a_small_rectangle(tmp_path):
    import json

    run = _granular_bif("finite-size-diagram", "--dim", "2", "--length", "30", "--cells", "15", "--degree", "1",
                        "--gamma-min", "0.895", "--gamma-max", "0.905", "--points", "3", "--no-resolution-check",
                        "--out", str(tmp_path))
    assert run.returncode == 0, run.stderr
    assert "rectangle 30 x 18" in run.stdout
    data = json.loads((tmp_path / "finite-size-diagram.json").read_text())
    assert data["domain"] == {"dim": 2, "shape": "rectangle", "length": 30.0, "width": 18.0, "cells": 15, "degree": 1}
    gamma = np.array(data["spinodal"]["gamma"])
    assert np.max(np.abs(gamma - [0.895, 0.9, 0.905])) < 1e-9
    # P1 at 2 diameters per cell: the stripe mode's k^2 is pi^2/L^2 to (k h)^2/12 ~ 4e-3 of itself,
    # which moves the branch point by that fraction of its distance to the bulk spinodal
    bulk = np.array(data["bulk"]["spinodal"])
    analytic = np.array([finite_size_spinodal(PARAMS, math.pi / 30.0, g) for g in gamma])
    assert np.all(np.abs(np.array(data["spinodal"]["f"]) - analytic) < 5e-3 * (analytic - bulk))
    binodal = np.array(data["binodal"]["f"])
    assert np.all(binodal > np.array(data["bulk"]["binodal"])) and np.all(binodal < bulk)


@pytest.mark.parametrize("args", [["--domain", "disk"], ["--length", "20", "--width", "20"]])
def test_command_refuses_a_double_first_mode_in_one_line(args):
    # the whole disk's cos(theta) and sin(theta), a square's (1, 0) and (0, 1): no simple kernel to continue
    run = _granular_bif("finite-size-diagram", "--dim", "2", *args)
    lines = run.stderr.strip().splitlines()
    assert run.returncode == 2 and len(lines) == 1 and "--domain" in lines[0], run.stderr


def test_half_disk_branch_point_curve_is_the_dispersion_relations_at_its_first_mode():
    # the half-disk's first Neumann mode is cos(theta) J_1(k r), k = j'_11/a; P2 on curved cells
    # of size 1 (diameter 20) puts its k^2 within ~1e-5 of itself, well inside the tolerance
    from scipy.special import jnp_zeros

    domain = Domain(2, "half-disk", 20.0, None, 20, 2)
    settings = FiniteSizeSettings(gamma_min=0.85, gamma_max=0.95, points=3, binodal=False, resolution_check=False)
    diagram = finite_size_diagram(PARAMS, domain, settings)
    k = jnp_zeros(1, 1)[0] / 10.0
    reference = [finite_size_spinodal(PARAMS, k, g) for g in diagram.spinodal["gamma"]]
    assert np.max(np.abs(np.array(diagram.spinodal["f"]) - reference)) < 1e-6
    assert not diagram.stops


def test_grid_values_a_curve_does_not_reach_are_null_in_the_json():
    # past Gamma_c the bulk curves have no point, and near it the box's legs stop (at Gamma =
    # 1.157059 on L = 100, f -> 1): those grid values are written as null, never as NaN
    import json

    from bifurcation import io
    from forms.finite_size import FiniteSizeDiagram

    gamma = [1.1, 1.2]
    curve = {"gamma": gamma, "f": [0.99, math.nan], "p": [30.0, math.nan]}
    diagram = FiniteSizeDiagram(Domain(1, "interval", 100.0, None, 400, 2), np.array(gamma), curve, dict(curve),
                                {"gamma": gamma, "spinodal": [0.99, math.nan], "binodal": [0.98, math.nan]},
                                resolution={"cells": 200, "spinodal": [1e-9, math.nan], "binodal": [2e-6, math.nan]})
    written = json.loads(io.dumps(diagram.as_json()))
    assert written["resolution"]["binodal"] == [2e-6, None]
    for name in ("spinodal", "binodal"):
        assert written[name]["f"] == [0.99, None] and written[name]["p"] == [30.0, None]
    assert written["bulk"]["binodal"] == [0.98, None] and written["bulk"]["gamma"] == gamma
