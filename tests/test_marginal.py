"""The resolution floor of the eigen-analysis and the marginal flag (bifurcation.eigen), against
an analytic spectrum, the Morse index of multi-front states (n fronts: n - 1 unstable modes) and
the exponential law of their front interaction; the reflection that builds those states
(forms.reflection)."""
import functools
import math

import numpy as np
import pytest
import ufl
from dolfinx import fem
from petsc4py import PETSc

from bifurcation import _compat
from bifurcation.eigen import StabilitySettings, StabilitySolver
from bifurcation.problem import BifurcationProblem
from forms import phase_separated as ps
from forms.parameters import preset
from forms.reflection import mirror_coordinates, two_front_state

LENGTH, CELLS = 50.0, 200
GAMMA, FILLING = 0.9, 0.8


def _neumann_problem(comm, c):
    """-u'' + c u on [0, LENGTH] with no-flux ends, P1: du/dt = u'' - c u, so lambda_k = -(c + mu_k)."""
    mesh = _compat.interval_mesh(comm, CELLS, LENGTH)
    V = _compat.function_space(mesh, ("Lagrange", 1))
    u, v, w = fem.Function(V), ufl.TestFunction(V), ufl.TrialFunction(V)
    constant = fem.Constant(mesh, PETSc.ScalarType(c))
    residual = (ufl.inner(ufl.grad(u), ufl.grad(v)) + constant * u * v) * ufl.dx
    return BifurcationProblem(residual, u, {"c": constant}, mass=w * v * ufl.dx)


def _discrete_mu(k):
    """The k-th eigenvalue of P1 stiffness against the consistent mass on a uniform Neumann mesh
    (eigenvectors cos(k pi x_j / L) at the nodes): 6/h^2 (1 - cos t)/(2 + cos t), t = k pi h / L."""
    h = LENGTH / CELLS
    t = k * math.pi * h / LENGTH
    return 6.0 / h**2 * (1.0 - math.cos(t)) / (2.0 + math.cos(t))


def _spectrum(comm, c):
    solver = StabilitySolver(_neumann_problem(comm, c), StabilitySettings(nev=6))
    try:
        return solver.compute()
    finally:
        solver.destroy()


def _nearest(stability, value):
    return stability.eigenvalues[int(np.argmin(np.abs(stability.eigenvalues - value)))]


@pytest.mark.mpi
@pytest.mark.parametrize("delta", [0.0, 2e-16, -2e-16, 1e-15, -1e-15])
def test_an_eigenvalue_below_the_floor_is_marginal_never_stable(comm, delta):
    # c = -mu_1 + delta: lambda_1 = -delta, far below the floor; lambda_0 = mu_1 - delta > 0 (the
    # constant mode) is resolved and unstable, lambda_k < 0 for k >= 2
    mu1 = _discrete_mu(1)
    stability = _spectrum(comm, -mu1 + delta)
    assert 1e-15 < stability.floor < 1e-11
    assert stability.marginal and stability.n_marginal == 1
    assert stability.n_unstable == 1
    # the floor bounds the error of the computed eigenvalue: here the whole of it
    assert abs(_nearest(stability, -delta) + delta) <= stability.floor
    assert record_keys(stability) >= {"floor", "n_marginal", "marginal"}


def record_keys(stability):
    record = stability.as_record()
    assert record["marginal"] is stability.marginal and record["floor"] == stability.floor
    return set(record)


@pytest.mark.mpi
@pytest.mark.parametrize("delta", [1e-12, -1e-12, 1e-8])
def test_an_eigenvalue_above_the_floor_has_its_analytic_sign_and_value(comm, delta):
    mu1 = _discrete_mu(1)
    stability = _spectrum(comm, -mu1 + delta)
    assert not stability.marginal and stability.n_marginal == 0
    assert stability.n_unstable == (1 if delta > 0 else 2)
    computed = _nearest(stability, -delta)
    assert abs(computed.imag) <= stability.floor
    assert abs(computed.real + delta) <= stability.floor + 1e-9 * abs(delta)  # SLEPc's relative tolerance
    # the rest of the spectrum to the analytic values (to what SLEPc's tolerance on the residual of
    # the shifted-and-inverted operator gives the eigenvalues away from the target: 2e-8 seen)
    for k in (0, 2, 3):
        expected = -(-mu1 + delta + _discrete_mu(k))
        assert abs(_nearest(stability, expected).real - expected) <= 1e-6 * abs(expected)


def test_mirror_coordinates_map_each_copy_onto_the_source():
    x = np.array([0.0, 10.0, 25.0, 40.0, 50.0, 60.0, 75.0])
    assert np.allclose(mirror_coordinates(x, 25.0, 3, False), [0.0, 10.0, 25.0, 10.0, 0.0, 10.0, 25.0])
    assert np.allclose(mirror_coordinates(x[x <= 50.0], 25.0, 2, True), [25.0, 15.0, 0.0, 15.0, 25.0])


@functools.lru_cache(maxsize=None)
def _analysed(length, flip=False):
    """(f_gas, Stability) of the two-front state on [0, length], computed once per module."""
    params = preset("fig3")
    model, state = two_front_state(params, length, FILLING, GAMMA, 4, flip)
    assert model.domain.cells == 2 * round(4 * length / 2) and model.domain.length == length
    solver = StabilitySolver(model.problem, ps.STABILITY)
    try:
        return ps.coexistence(model)["f_gas"], solver.compute()
    finally:
        solver.destroy()
        state.destroy()


@pytest.mark.parametrize("flip", [False, True])
def test_two_front_state_at_L50_has_morse_index_one(flip):
    # clusters at both walls, or one in the centre: two fronts, one unstable mode, resolved
    _, two = _analysed(LENGTH, flip)
    assert two.n_unstable == 1 and not two.marginal
    assert two.eigenvalues[0].real > 1e3 * two.floor


def test_one_front_state_at_the_same_f_is_stable_and_resolved():
    model, _, state = ps.cluster_state(preset("fig3"), LENGTH, FILLING, GAMMA)
    solver = StabilitySolver(model.problem, ps.STABILITY)
    one = solver.compute()
    solver.destroy()
    state.destroy()
    assert one.n_unstable == 0 and not one.marginal
    assert one.eigenvalues[0].real < -1e3 * one.floor


def test_two_front_state_at_L100_is_unstable_or_marginal_never_stable():
    _, two = _analysed(2 * LENGTH)
    assert two.n_unstable == 1 or two.marginal
    assert not (two.n_unstable == 0 and not two.marginal)


def test_front_interaction_decays_like_exp_minus_d_over_xi():
    xi = ps.gas_decay_length(preset("fig3"), GAMMA)
    rates, widths = [], []
    for length in (LENGTH, 2 * LENGTH):
        f_gas, two = _analysed(length)
        widths.append(length * (1 - FILLING) / (1 - f_gas))  # the gas layer between the two clusters
        rates.append(two.eigenvalues[0].real)
    assert rates[0] > 0 and rates[1] > 0
    predicted = math.exp(-(widths[1] - widths[0]) / xi)  # 5.4e-5 here
    assert 0.5 < (rates[1] / rates[0]) / predicted < 2.0
