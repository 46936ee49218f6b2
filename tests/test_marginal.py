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
from bifurcation.continuation import ContinuationSettings, continuation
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


def _wandering_problem(comm, amplitude):
    """-u'' + c(p) u with c = -mu_1 + amplitude cos(50 p): lambda_1 = -amplitude cos(50 p) changes
    sign at p = (pi/2 + k pi)/50, while u = 0 is the solution at every p."""
    mesh = _compat.interval_mesh(comm, CELLS, LENGTH)
    V = _compat.function_space(mesh, ("Lagrange", 1))
    u, v, w = fem.Function(V), ufl.TestFunction(V), ufl.TrialFunction(V)
    p = fem.Constant(mesh, PETSc.ScalarType(0.0))
    c = -_discrete_mu(1) + amplitude * ufl.cos(50 * p)
    residual = (ufl.inner(ufl.grad(u), ufl.grad(v)) + c * u * v) * ufl.dx
    return BifurcationProblem(residual, u, {"p": p}, mass=w * v * ufl.dx)


def _continued(comm, amplitude):
    problem = _wandering_problem(comm, amplitude)
    solver = StabilitySolver(problem, StabilitySettings(nev=6))
    try:
        return continuation(problem, "p", (0.0, 0.1), ContinuationSettings(step=0.005, max_step=0.005), stability=solver)
    finally:
        solver.destroy()


@pytest.mark.mpi
def test_an_eigenvalue_wandering_below_the_floor_makes_no_branch_points(comm):
    # amplitude 5e-15: below the floor (2e-14), above the rounding of the computed eigenvalue (3e-15).
    # With a floor of 1e-18 instead the run reports 2 branch points here, where nothing is resolved
    branch = _continued(comm, 5e-15)
    assert len(branch.points) > 15
    assert all(point.stability["marginal"] and point.stability["n_unstable"] == 1 for point in branch.points)
    assert not branch.branch_points and not branch.unlocated


@pytest.mark.mpi
def test_an_eigenvalue_crossing_above_the_floor_gives_its_analytic_branch_points(comm):
    branch = _continued(comm, 1e-4)
    assert not any(point.stability["marginal"] for point in branch.points)
    expected = [(math.pi / 2 + k * math.pi) / 50 for k in range(2)]
    assert [round(bp.value, 8) for bp in branch.branch_points] == [round(value, 8) for value in expected]
    assert not branch.unlocated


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
    # counted by inertia at J + floor M: the eigenvalues above the floor, whatever the pivot of lambda_1
    assert stability.count == "inertia" and stability.n_unstable == 1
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
        widths.append(length * (1 - FILLING) / (1 - f_gas))  # the gas beside the centred cluster, both walls' layers
        rates.append(two.eigenvalues[0].real)
    assert rates[0] > 0 and rates[1] > 0
    predicted = math.exp(-(widths[1] - widths[0]) / xi)  # 5.4e-5 here
    assert 0.5 < (rates[1] / rates[0]) / predicted < 2.0


def test_a_two_front_branch_followed_on_the_full_box_from_its_unfolded_state_is_the_unfolded_branch():
    # From the unfolded state the full box's own corrector follows the branch (12 steps towards
    # larger f), one unstable eigenvalue all along and no branch point; its last state is the
    # unfolded half-box state at that f, up to the corrector's tolerance (the same discrete steady state)
    from dataclasses import replace

    from bifurcation.events import Fold
    from bifurcation.switching import ConfirmedStability
    from petsc4py import PETSc

    params = preset("fig3")
    model, state = two_front_state(params, LENGTH, FILLING, GAMMA, 4)
    solver = ConfirmedStability(model.problem, ps.STABILITY)
    try:
        branch = continuation(model.problem, "f", (0.6, 0.97), replace(ps.CONTINUATION, max_steps=12), events=[Fold()],
                              stability=solver)
    finally:
        solver.destroy()
        state.destroy()
    assert len(branch.points) == 13 and branch.points[-1].parameters["f"] > FILLING + 0.02
    assert all(p.stability["n_unstable"] == 1 and not p.stability["marginal"] for p in branch.points)
    assert not branch.branch_points and not branch.events_of("fold")
    last = branch.last
    _, unfolded = two_front_state(params, LENGTH, last.p, GAMMA, 4)
    difference = last.u.copy()
    difference.axpy(-1.0, unfolded.u)
    assert difference.norm(PETSc.NormType.NORM_INFINITY) < 1e-8 * unfolded.u.norm(PETSc.NormType.NORM_INFINITY)
    assert abs(last.s[0] - unfolded.s[0]) < 1e-10
    difference.destroy()
    unfolded.destroy()
