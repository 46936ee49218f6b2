"""The engine on the Bratu problem u'' + lambda exp(u) = 0, whose 1D solutions are known exactly."""
import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq

from bifurcation.continuation import ContinuationSettings, continuation
from bifurcation.events import Fold
from studies.bratu import LAMBDA_1D, bratu_problem


def exact_mean(lam: float, upper: bool) -> float:
    """int_0^1 u dx of u = -2 ln(cosh((x - 1/2) theta/2) / cosh(theta/4)), theta = sqrt(2 lam) cosh(theta/4)."""
    g = lambda theta: theta - np.sqrt(2 * lam) * np.cosh(theta / 4)
    theta_fold = brentq(lambda t: 1 - np.sqrt(2 * lam) * np.sinh(t / 4) / 4, 1e-9, 50.0)  # g'(theta) = 0
    theta = brentq(g, theta_fold, 60.0) if upper else brentq(g, 0.0, theta_fold)
    u = lambda x: -2 * np.log(np.cosh((x - 0.5) * theta / 2) / np.cosh(theta / 4))
    return quad(u, 0, 1, epsabs=1e-13, epsrel=1e-12, limit=200)[0]


def test_exact_fold_value_of_the_reference():
    # lambda* = max over theta of 2 theta^2 / cosh(theta/4)^2: the known value the tests use.
    theta = brentq(lambda t: 1 - t / 4 * np.tanh(t / 4), 1.0, 10.0)
    assert abs(2 * theta**2 / np.cosh(theta / 4) ** 2 / 4 - LAMBDA_1D) < 1e-14


def _branch_1d(cells, step=0.1, degree=1):
    problem = bratu_problem(cells, 1, degree=degree, lam=1.0)
    settings = ContinuationSettings(step=step, max_step=0.5, max_steps=100)
    return continuation(problem, "lambda", (0.5, 4.0), settings, events=[Fold()])


def test_1d_fold_and_upper_branch_converge_at_the_p1_rate():
    folds, upper = [], []
    for cells in (25, 50, 100):
        branch = _branch_1d(cells)
        (fold,) = branch.events_of("fold")
        folds.append(fold.value)
        assert branch.stop_reason == "parameter bound"
        lam, mean = branch.values("lambda"), branch.values("u_mean")
        # past the fold: lambda falls again while the solution keeps growing, down to the bound
        after = np.arange(len(lam)) > fold.index
        assert np.all(np.diff(lam[after]) < 0) and np.all(np.diff(mean) > 0)
        assert lam[-1] == 0.5
        upper.append(mean[-1])
    fold_error = np.abs(np.array(folds) - LAMBDA_1D)
    mean_error = np.abs(np.array(upper) - exact_mean(0.5, upper=True))
    assert np.all(np.log2(fold_error[:-1] / fold_error[1:]) > 1.9)
    assert np.all(np.log2(mean_error[:-1] / mean_error[1:]) > 1.8)
    assert mean_error[-1] < 1e-2 * exact_mean(0.5, upper=True)


def test_fold_location_does_not_depend_on_the_steps():
    # Two runs whose accepted points differ: the located folds agree to the event tolerance.
    a = _branch_1d(40, step=0.05).events_of("fold")[0]
    b = _branch_1d(40, step=0.37).events_of("fold")[0]
    assert abs(a.value - b.value) < 1e-10
    assert abs(a.record["functionals"]["u_mean"] - b.record["functionals"]["u_mean"]) < 1e-5


def test_p2_fold_converges_faster():
    errors = [abs(_branch_1d(cells, degree=2).events_of("fold")[0].value - LAMBDA_1D) for cells in (8, 16)]
    assert np.log2(errors[0] / errors[1]) > 3.5  # P2: the eigenvalue-like fold converges like h^4


def test_2d_fold_self_convergence_and_known_value():
    folds = []
    for cells in (8, 16, 32):
        problem = bratu_problem(cells, 2)
        branch = continuation(problem, "lambda", (0.0, 7.5), ContinuationSettings(step=0.3, max_steps=60), events=[Fold()])
        folds.append(branch.events_of("fold")[0].value)
    differences = np.abs(np.diff(folds))
    assert np.log2(differences[0] / differences[1]) > 1.8
    extrapolated = folds[-1] - (folds[-2] - folds[-1]) / 3  # Richardson for h^2
    assert abs(extrapolated - 6.80812) < 2e-4
