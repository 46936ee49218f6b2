"""The spatial problem on meshes: homogeneous states, the spectrum against the dispersion relation,
branch points against the analytic finite-size spinodal, and invariance of the stability result."""
import math

import numpy as np
import pytest

from bifurcation.continuation import ContinuationSettings, continuation
from bifurcation.eigen import StabilitySettings, StabilitySolver
from bifurcation.newton import LinearSystem, correct
from forms.homogeneous import homogeneous_state, spinodal
from forms.parameters import preset
from forms.spatial import Domain, dispersion, finite_size_spinodal, marginal_k2, spatial_model

PARAMS = preset("fig3")


def _rates(errors):
    errors = np.asarray(errors)
    return np.log2(errors[:-1] / errors[1:])


@pytest.mark.parametrize("domain", [Domain(1, "interval", 50.0, None, 100, 1), Domain(1, "interval", 50.0, None, 40, 2),
                                    Domain(2, "rectangle", 10.0, None, 8, 1), Domain(2, "disk", 10.0, None, 6, 2)])
@pytest.mark.parametrize("f", [0.3, 0.84, 0.99])
def test_homogeneous_state_on_the_mesh_is_the_0d_one(domain, f):
    model = spatial_model(PARAMS, domain, 0.5)
    model.set_homogeneous(f)
    model.problem.u.x.array[:] += 1e-3 * np.cos(np.arange(model.problem.u.x.array.size))  # a perturbed guess
    system = LinearSystem(model.problem, "f")
    unit = system.zero_state()
    unit.p = 1.0
    result = correct(system, system.state(), unit, f)
    assert result.converged
    P = math.exp(result.state.s[0])
    reference = float(homogeneous_state(PARAMS, f).p)
    eps = model.eps_values()
    assert abs(P - reference) <= 1e-12 * reference
    assert np.all(np.abs(eps - (1 - f) / f) <= 1e-12 * (1 - f) / f)
    system.destroy()


def _spectrum_errors(domain_for, cells, f, count):
    """Largest error of the `count` eigenvalues nearest zero against the dispersion relation, relative
    to the largest of them (one eigenvalue may sit next to zero, where a relative error means nothing)."""
    errors = []
    for n in cells:
        domain = domain_for(n)
        model = spatial_model(PARAMS, domain, f)
        solver = StabilitySolver(model.problem, StabilitySettings(nev=count))
        computed = solver.compute().eigenvalues.real
        solver.destroy()
        modes = domain.neumann_modes(4 * count)
        exact = np.array([dispersion(PARAMS, f, k) for k, _, _ in modes])
        scale = np.max(np.abs(computed[:count]))
        errors.append(max(np.min(np.abs(value - exact)) for value in computed[:count]) / scale)
    return errors


@pytest.mark.parametrize("degree, rate", [(1, 2), (2, 4)])
def test_interval_spectrum_converges_at_the_element_rate(degree, rate):
    cells = [25, 50, 100] if degree == 1 else [12, 25, 50]
    errors = _spectrum_errors(lambda n: Domain(1, "interval", 60.0, None, n, degree), cells, 0.84, 6)
    assert errors[-1] < (1e-2 if degree == 1 else 1e-4)
    assert np.all(_rates(errors) > rate - 0.15), errors


@pytest.mark.parametrize("shape, degree, rate", [("rectangle", 1, 2), ("rectangle", 2, 4), ("disk", 1, 2), ("disk", 2, 4)])
def test_2d_spectrum_converges_at_the_element_rate(shape, degree, rate):
    cells = [8, 16, 32] if degree == 1 else [6, 12, 24]
    errors = _spectrum_errors(lambda n: Domain(2, shape, 16.0, None, n, degree), cells, 0.84, 4)
    assert np.all(_rates(errors) > rate - 0.3), errors


def test_dispersion_relation_is_marginal_where_the_finite_size_spinodal_is():
    # the two 0D ingredients of the analytic branch point agree with each other and with the bulk spinodal
    bulk = float(spinodal(PARAMS).f[0])
    assert abs(float(marginal_k2(PARAMS, bulk))) < 1e-9
    for L in (25.0, 100.0):
        k = math.pi / L
        f = finite_size_spinodal(PARAMS, k)
        assert f > bulk
        assert abs(float(dispersion(PARAMS, f, k))) < 1e-10


def _first_branch_point(L, degree=2, unknown="log", mass="thermal", window=0.004):
    target = finite_size_spinodal(PARAMS, math.pi / L)
    model = spatial_model(PARAMS, Domain(1, "interval", L, None, int(4 * L), degree), target - window,
                          unknown=unknown, mass=mass)
    solver = StabilitySolver(model.problem)
    branch = continuation(model.problem, "f", (target - window, target + window),
                          ContinuationSettings(step=window / 2, max_step=window / 2), stability=solver)
    solver.destroy()
    return branch, target


@pytest.mark.parametrize("L", [25.0, 50.0, 100.0, 200.0])
def test_first_branch_point_is_the_analytic_finite_size_spinodal(L):
    branch, target = _first_branch_point(L)
    first = branch.branch_points[0]
    assert first.kind == "pitchfork" and first.multiplicity == 1
    assert (first.count_before, first.count_after) == (0, 1)
    assert abs(first.value - target) < 1e-8
    assert first.record["parameter_error"] < 1e-9


@pytest.mark.parametrize("unknown, mass", [("zeta", "thermal"), ("log", "l2"), ("zeta", "l2")])
def test_crossings_do_not_depend_on_the_unknown_or_the_mass(unknown, mass):
    reference, _ = _first_branch_point(50.0, 1)
    other, _ = _first_branch_point(50.0, 1, unknown, mass)
    crossing = reference.branch_points[0].value
    assert len(other.branch_points) == 1 and abs(other.branch_points[0].value - crossing) < 1e-9
    for branch in (reference, other):  # the same step function of f (the points themselves differ)
        counts = {p.parameters["f"]: p.stability["n_unstable"] for p in branch.points}
        assert all(count == (f > crossing) for f, count in counts.items())
    first = lambda branch: np.array(branch.points[0].stability["eigenvalues_re"][:3])
    if mass == "thermal":  # the thermal rates are physical: the same in either unknown
        assert np.allclose(first(other), first(reference), rtol=1e-8)
    else:  # the l2 mass changes the rates
        assert np.max(np.abs(first(other) / first(reference) - 1)) > 0.1


def test_unstable_count_is_the_number_of_growing_neumann_modes():
    # deep in the spinodal region: many unstable modes, more than the eigenvalues computed
    domain = Domain(1, "interval", 100.0, None, 200, 2)
    model = spatial_model(PARAMS, domain, 0.9)
    solver = StabilitySolver(model.problem, StabilitySettings(nev=4))
    stability = solver.compute()
    solver.destroy()
    exact = sum(dispersion(PARAMS, 0.9, k) > 0 for k, _, _ in domain.neumann_modes(60))
    assert exact > 8 and stability.count == "inertia" and stability.n_unstable == exact


@pytest.mark.parametrize("shape, mode, multiplicity, kind", [("rectangle", "(1, 0)", 1, "pitchfork"),
                                                               ("disk", "m = 1, l = 1", 2, "pitchfork")])
def test_first_2d_branch_point_and_its_multiplicity(shape, mode, multiplicity, kind):
    domain = Domain(2, shape, 16.0, None, 16, 1)
    k, exact_multiplicity, label = domain.neumann_modes(1)[0]
    assert (label, exact_multiplicity) == (mode, multiplicity)
    target = finite_size_spinodal(PARAMS, k)
    model = spatial_model(PARAMS, domain, target - 0.01)
    solver = StabilitySolver(model.problem)
    branch = continuation(model.problem, "f", (target - 0.01, target + 0.01),
                          ContinuationSettings(step=0.005, max_step=0.005), stability=solver)
    first = branch.branch_points[0]
    assert (first.kind, first.multiplicity, first.count_after - first.count_before) == (kind, multiplicity, multiplicity)
    assert abs(first.value - target) < 2e-3  # P1 on a coarse mesh: the discretisation error
    solver.destroy()


def test_disk_axisymmetric_mode_is_a_transcritical_branch_point():
    # m = 0 modes have a nonzero quadratic coefficient (int J_0^3 r dr != 0): no symmetry makes them pitchforks
    domain = Domain(2, "disk", 16.0, None, 12, 1)
    k = next(k for k, _, label in domain.neumann_modes(8) if label == "m = 0, l = 1")
    target = finite_size_spinodal(PARAMS, k)
    model = spatial_model(PARAMS, domain, target - 0.004)
    solver = StabilitySolver(model.problem)
    branch = continuation(model.problem, "f", (target - 0.004, target + 0.006),
                          ContinuationSettings(step=0.002, max_step=0.002), stability=solver)
    kinds = {round(bp.value, 3): bp.kind for bp in branch.branch_points}
    nearest = min(branch.branch_points, key=lambda bp: abs(bp.value - target))
    assert nearest.kind == "branch_point" and nearest.multiplicity == 1, kinds
    assert nearest.quadratic_coefficient > 1e-2
    solver.destroy()


def test_branch_point_in_gamma_at_fixed_f_is_where_the_dispersion_relation_says():
    # continued in Gamma at f = 0.84 (L = 50): the uniform gas regains stability as shaking grows,
    # the count falls at the Gamma where F k^2 + dPhi/dzeta = 0 for k = pi/L
    from scipy.optimize import brentq

    L, f = 50.0, 0.84
    k2 = (math.pi / L) ** 2
    analytic = brentq(lambda g: float(marginal_k2(PARAMS, f, g)) - k2, 0.9, 1.15, xtol=1e-14)
    model = spatial_model(PARAMS, Domain(1, "interval", L, None, 200, 2), f, analytic - 0.01)
    solver = StabilitySolver(model.problem)
    branch = continuation(model.problem, "gamma", (analytic - 0.01, analytic + 0.01),
                          ContinuationSettings(step=0.004, max_step=0.004), stability=solver)
    solver.destroy()
    crossings = [bp for bp in branch.branch_points if (bp.count_before, bp.count_after) == (1, 0)]
    assert len(crossings) == 1 and abs(crossings[0].value - analytic) < 1e-8
    assert crossings[0].record["parameters"]["f"] == f
