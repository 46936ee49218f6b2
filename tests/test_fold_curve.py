"""Two-parameter continuation of folds (minimally augmented system) and cusp detection."""
import numpy as np
import pytest
import ufl
from dolfinx import fem, mesh
from mpi4py import MPI
from petsc4py import PETSc

from bifurcation import _compat
from bifurcation.continuation import ContinuationSettings, continuation
from bifurcation.events import Fold
from bifurcation.fold_curve import fold_curve
from bifurcation.problem import BifurcationProblem
from studies.bratu import bratu_problem

FOLD_SETTINGS = ContinuationSettings(step=0.05, max_steps=200, prefix="bif_fold_")


def cusp_normal_form():
    """x^3 - mu x + lambda = 0 on one DG0 cell: folds on 27 lambda^2 = 4 mu^3, a cusp at the origin."""
    domain = mesh.create_unit_interval(MPI.COMM_SELF, 1)
    V = _compat.function_space(domain, ("DG", 0))
    x, v = fem.Function(V), ufl.TestFunction(V)
    x.x.array[:] = 1.5
    lam, mu = fem.Constant(domain, PETSc.ScalarType(-2.0)), fem.Constant(domain, PETSc.ScalarType(1.0))
    return BifurcationProblem((x**3 - mu * x + lam) * v * ufl.dx, x, {"lambda": lam, "mu": mu},
                              functionals={"x": x * ufl.dx})


def test_cusp_normal_form():
    problem = cusp_normal_form()
    branch = continuation(problem, "lambda", (-2, 2), ContinuationSettings(step=0.05), events=[Fold()],
                          keep_event_states=True)
    fold = branch.events_of("fold")[0]
    assert abs(fold.value - 2 / 27**0.5) < 1e-10  # lambda* = 2 (mu/3)^(3/2) at mu = 1
    curve = fold_curve(problem, fold, "mu", (-1.0, 2.0), ContinuationSettings(**{**FOLD_SETTINGS.__dict__, "direction": -1}))
    lam, mu = curve.values("lambda"), curve.values("mu")
    assert np.max(np.abs(27 * lam**2 - 4 * mu**3)) < 1e-12
    (cusp,) = curve.events_of("cusp")
    assert abs(cusp.record["parameters"]["mu"]) < 1e-10 and abs(cusp.record["parameters"]["lambda"]) < 1e-10
    # through the cusp onto the other fold curve, lambda < 0, out to the bound mu = 2
    assert curve.stop_reason == "parameter bound" and mu[-1] == 2.0 and lam[-1] < 0
    assert abs(lam[-1] + 2 * (2 / 3) ** 1.5) < 1e-12


@pytest.mark.mpi
@pytest.mark.parametrize("cells", [60, 200])
def test_bratu_fold_curve_matches_one_parameter_folds(cells):
    # Fold curve of u'' + lambda exp(u) + mu = 0 from mu = 0 to the bound mu = 0.5, against the
    # fold located by one-parameter continuation in lambda at mu = 0.5 (a second method). J is
    # singular along the curve; 60 cells take the dense path in serial, 200 the whole bordered matrix.
    problem = bratu_problem(cells, lam=1.0, mu=0.0)
    fold = continuation(problem, "lambda", (0.5, 4.0), ContinuationSettings(step=0.1), events=[Fold()],
                        keep_event_states=True).events_of("fold")[0]
    curve = fold_curve(problem, fold, "mu", (0.0, 0.5), FOLD_SETTINGS)
    assert curve.stop_reason == "parameter bound" and curve.values("mu")[-1] == 0.5
    at_half = bratu_problem(cells, lam=0.5, mu=0.5)
    direct = continuation(at_half, "lambda", (0.3, 4.0), ContinuationSettings(step=0.1), events=[Fold()]).events_of("fold")
    assert abs(curve.values("lambda")[-1] - direct[0].value) < 1e-9
    assert np.all(np.diff(curve.values("lambda")) < 0)  # a uniform source lowers the fold
    assert not curve.events_of("cusp")


def test_granular_spinodal_curve_against_the_0d_solver():
    # The spinodal as a fold in ln P (f a functional), continued in Gamma: the (Gamma, f) spinodal
    # curve, compared with the roots of dp/df of the independent 0D code.
    from forms.homogeneous import negative_compressibility
    from forms.homogeneous_branch import homogeneous_problem, spinodal_test
    from forms.parameters import preset

    params = preset("fig2", gamma=0.9)
    problem = homogeneous_problem(params, 0.5, unknown="f")
    lnP = problem.get_parameter("lnP")
    fold = continuation(problem, "lnP", (lnP, lnP + 3), ContinuationSettings(step=0.05), events=[spinodal_test("lnP", "f")],
                        keep_event_states=True).events[0]
    curve = fold_curve(problem, fold, "gamma", (0.62, 0.9), ContinuationSettings(**{**FOLD_SETTINGS.__dict__, "direction": -1}))
    gamma, f = curve.values("gamma"), curve.values("filling")
    assert curve.stop_reason == "parameter bound" and gamma[-1] == 0.62
    reference = np.array([negative_compressibility(params, g)[0][0] for g in gamma[::4]])
    assert np.max(np.abs(f[::4] - reference)) < 1e-10
