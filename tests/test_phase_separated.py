"""Phase-separated branches of the spatial model (forms.phase_separated). 1D: checked against the
area rule (forms.area_rule.binodal), a second, independent way to the coexisting P* and f_gas. 2D:
a rectangle's stripes against the 1D branch, the half-disk's against the Bessel wavenumbers and
the mirror symmetry."""
import math

import numpy as np
import pytest

from bifurcation.continuation import ContinuationSettings, continuation
from bifurcation.eigen import StabilitySolver
from forms import phase_separated as ps
from forms.area_rule import binodal
from forms.parameters import preset
from forms.spatial import Domain, finite_size_spinodal, mode_wavenumber, spatial_model

GAMMA = 0.9


def _branch_point(params, length, cells, degree=1):
    model = spatial_model(params, Domain(1, "interval", length, None, cells, degree), 0.79, GAMMA)
    stability = StabilitySolver(model.problem, ps.STABILITY)
    _, point = ps.first_branch_point(model, (0.79, 0.83), stability)
    stability.destroy()
    return model, point


def test_both_switched_branches_are_inhomogeneous_subcritical_and_stable_after_their_fold():
    params = preset("fig3")
    model, point = _branch_point(params, 100.0, 400)
    assert point.kind == "pitchfork"
    branches = ps.follow(model, point, (0.5, 0.97), keep_states=True)
    star = binodal(params, GAMMA)
    assert [b.switched.sign for b in branches] == [1, -1]
    for b in branches:
        assert b.branch.stop_reason == "parameter bound" and b.rows[-1]["f"] == 0.97
        assert b.switched.leaves == -1  # subcritical: the branch leaves towards smaller f
        f = np.array([row["f"] for row in b.rows])
        # never back on the homogeneous branch, measured on the kept profiles rather than on the
        # extremes the branch reports: the density n = 1/zeta spreads over the interval (standard
        # deviation over the nodes, trapezoid weights: a homogeneous state's is rounding, 1e-16; the
        # smallest here, at the first point after the switch, measured 4.4e-3), and by Popoviciu's
        # inequality, var(n) <= (n_max - n_min)^2/4, the reported extremes enclose that spread
        assert len(b.states) == len(b.branch.points)
        spread, log_range = [], []
        for state, at in zip(b.states, b.branch.points):
            x, u = ps.gathered_profile(model, state.u)
            n, w = 1 / (1 + np.exp(u)), np.diff(x, prepend=x[0]) / 2 + np.diff(x, append=x[-1]) / 2
            var = w @ (n - w @ n / w.sum()) ** 2 / w.sum()
            reported = 1 / (1 + at.observables["eps_min"]) - 1 / (1 + at.observables["eps_max"])
            assert var <= reported**2 / 4 * (1 + 1e-12)
            spread.append(math.sqrt(var))
            log_range.append(np.ptp(u))
        assert min(spread) > 1e-3
        assert b.contrast > 1.05 and b.contrast == pytest.approx(math.exp(min(log_range)), rel=1e-12)
        assert log_range[-1] > math.log(1e50)  # the cluster's core at close packing: eps_min ~ 1e-57
        (fold,) = b.folds
        assert f.min() == pytest.approx(fold["f"], abs=1e-3) and fold["f"] < star.f_gas[0] + 0.05
        # one unstable mode from the branch point to the fold, where the branch gains stability, and
        # none after it: the fold is the only change of the count (spurious eigenvalues of inexact
        # shift-and-invert solves, or an unstable one leaving the window, would add false pairs)
        counts = np.array([row["n_unstable"] for row in b.rows])
        index = int(np.argmin(f))
        (change,) = b.stability_changes
        assert change["kind"] == "fold" and (change["n_unstable_before"], change["n_unstable_after"]) == (1, 0)
        assert np.all(counts[:index - 1] == 1)
        assert np.all(counts[index + 1:] == 0)
        # on the stable stretch the pressure is the coexistence pressure of the area rule
        stable = (np.arange(len(f)) > index) & (f > 0.75) & (f < 0.9)
        p = np.array([row["p"] for row in b.rows])[stable]
        assert np.all(np.abs(p / star.P[0] - 1) < 1e-4)
    plus, minus = branches
    # mirror images (cluster at x = 0 or at x = L): the same fold
    assert abs(plus.folds[0]["f"] - minus.folds[0]["f"]) < 1e-9
    assert abs(plus.folds[0]["p"] - minus.folds[0]["p"]) < 1e-7


def _errors_at(params, gamma, length, f=0.8):
    """P and f_gas at filling f on the stable one-cluster branch, and their errors against the
    area rule: P1 at 4, 8 and 16 cells per diameter, P2 at 4, 8 and 16, each by Newton from the
    4-cell P1 state carried to the finer mesh."""
    star = binodal(params, gamma)
    coarse, _, state = ps.cluster_state(params, length, f, gamma)
    values, errors = {}, {}
    for degree in (1, 2):
        for per_diameter in (4, 8, 16):
            fine = spatial_model(params, Domain(1, "interval", length, None, int(per_diameter * length), degree), f, gamma)
            ps.solve_at(fine, ps.transfer(coarse, state, fine), f)
            c = ps.coexistence(fine)
            values[degree, per_diameter] = np.array([c["p"], c["f_gas"]])
            errors[degree, per_diameter] = np.abs(values[degree, per_diameter] - [star.P[0], star.f_gas[0]])
    return values, errors


def _rates(values, degree):
    """Observed orders of P and f_gas from the differences between successive meshes (the
    discretisation error alone, whatever the finite-size error)."""
    coarse = np.abs(values[degree, 4] - values[degree, 8])
    fine = np.abs(values[degree, 8] - values[degree, 16])
    return np.log2(coarse / fine)


@pytest.mark.parametrize("R, gamma", [pytest.param(0.0885, 0.9, marks=pytest.mark.mpi), (0.0, 0.9), (0.0885, 0.8),
                                      (0.0, 0.8)])
def test_pde_reproduces_the_area_rule_at_the_elements_rate(R, gamma):
    values, errors = _errors_at(preset("fig3", R=R), gamma, 200.0)
    for degree, order, slack in ((1, 2, 0.2), (2, 4, 0.5)):
        assert np.all(np.abs(_rates(values, degree) - order) < slack)
        # the error against the area rule itself falls at that rate: at L = 200 the gas between
        # the front and the wall is ~100 diameters wide, ~30 decay lengths, so nothing but the
        # mesh is left of it
        for coarse, fine in ((4, 8), (8, 16)):
            assert np.all(np.abs(np.log2(errors[degree, coarse] / errors[degree, fine]) - order) < slack)
    assert np.all(errors[1, 8] < 1e-3)
    assert np.all(errors[2, 8] < 1e-5)


@pytest.mark.parametrize("R", [0.0885, 0.0])
def test_gas_plateau_approaches_the_area_rule_exponentially_in_L(R):
    """On short intervals the gas between the front and the wall, D = L (1 - f)/(1 - f_gas*)
    long, has not relaxed to its plateau: f_gas - f_gas* ~ exp(-D/ell), ell = sqrt(F/Phi_zeta)
    at the area rule's gas (`ps.gas_decay_length`, 0D closures). The measured rate in L against
    that prediction (P2 at 8 cells per diameter, whose own error is far below these)."""
    params, f = preset("fig3", R=R), 0.8
    star = binodal(params, GAMMA)
    lengths = np.array([30.0, 40.0, 50.0])
    excess = []
    for length in lengths:
        coarse, _, state = ps.cluster_state(params, length, f, GAMMA)
        fine = spatial_model(params, Domain(1, "interval", length, None, int(8 * length), 2), f, GAMMA)
        ps.solve_at(fine, ps.transfer(coarse, state, fine), f)
        excess.append(ps.coexistence(fine)["f_gas"] - star.f_gas[0])
    excess = np.array(excess)
    assert np.all(excess > 0)  # the wall's gas is the front's tail: denser than the plateau
    rate = (1 - f) / ((1 - star.f_gas[0]) * ps.gas_decay_length(params, GAMMA))
    measured = -np.diff(np.log(excess)) / np.diff(lengths)
    assert np.all(np.abs(measured / rate - 1) < 5e-3)


def _stripe(params, domain):
    """The first branch point of `domain` (found near the dispersion relation's f for k = pi/L) and the
    half of its switched branch along +mode, followed without stability over (0.6, 0.9)."""
    target = finite_size_spinodal(params, math.pi / domain.length, GAMMA)
    model = spatial_model(params, domain, target - 0.01, GAMMA)
    stability = StabilitySolver(model.problem, ps.STABILITY)
    _, point = ps.first_branch_point(model, (target - 0.01, target + 0.01), stability)
    stability.destroy()
    k = mode_wavenumber(model, point.modes[0].u)
    (branch,) = ps.follow(model, point, (0.6, 0.9), stability=False, keep_states=True,
                          switch_settings=ps.SwitchSettings(amplitude=0.025, signs=(1,)))
    return model, point, k, branch


def _y_spread(model) -> float:
    """The largest spread of u = ln(zeta - 1) over the dofs sharing one x (the loaded state)."""
    V = model.problem.u.function_space
    n = V.dofmap.index_map.size_local
    x = np.round(V.tabulate_dof_coordinates()[:n, 0], 9)
    u = model.problem.u.x.array[:n]
    columns = np.unique(x, return_inverse=True)[1]
    return max(np.ptp(u[columns == c]) for c in range(columns.max() + 1))


def test_rectangle_stripe_branch_is_the_1d_branch_of_its_length():
    # The (1, 0) mode of L x 0.6 L does not depend on y, nor does the branch it starts: a stripe
    # cluster at one short wall, whose every state is the interval's. So the 2D branch must be the
    # 1D one to discretisation error. P2 on both: the interval's own error at the same cells along x
    # (against 4 times as many) bounds the 2D one, whose crossed diagonals add a vertex at every
    # half cell (measured: the 2D error is 0.2-0.45 of the 1D one at 30 cells).
    params = preset("fig3")
    L, cells, fillings = 30.0, 30, (0.8, 0.84, 0.88)

    def measured(domain):
        model, point, k, branch = _stripe(params, domain)
        (fold,) = branch.folds
        values = [fold["f"], fold["p"]]
        spreads = []
        for f in fillings:
            ps.state_at(model, branch, f)
            values.append(ps.coexistence(model)["p"])
            if domain.dim == 2:
                assert np.ptp(model.problem.u.x.array) > 10  # the stripe, from gas to the dense core
                spreads.append(_y_spread(model))
        assert point.kind == "pitchfork" and point.multiplicity == 1 and branch.switched.leaves == -1
        assert abs(k * L / math.pi - 1) < 1e-3, k  # the (1, 0) mode, not (0, 1) at k = pi/(0.6 L)
        branch.destroy()
        return np.array(values), max(spreads, default=0.0)

    plane, spread = measured(Domain(2, "rectangle", L, None, cells, 2))
    line, _ = measured(Domain(1, "interval", L, None, cells, 2))
    fine, _ = measured(Domain(1, "interval", L, None, 4 * cells, 2))
    assert np.all(np.abs(plane - fine) < np.abs(line - fine)), (plane - fine, line - fine)
    # and the differences are far below what the comparison must resolve: p falls by 2e-4 relative
    # along the stable stretch
    pressures = fine[2:]
    assert np.all(np.abs(plane / fine - 1) < 2e-5) and np.ptp(pressures) / pressures.max() > 1e-4
    # y-invariance: ln(zeta - 1) spans more than 10 along x; across y it varies only by the
    # discretisation error (at the gas-side wall, measured 2e-3; 2e-2 at half the cells)
    coarse = _stripe(params, Domain(2, "rectangle", L, None, cells // 2, 2))
    ps.state_at(coarse[0], coarse[3], fillings[0])
    assert spread < 1e-2 and _y_spread(coarse[0]) > 4 * spread


# First zeros of the Bessel derivatives J_m' (Abramowitz & Stegun 9.5): the Neumann wavenumbers
# j'_{m,1}/a of a disk of radius a, and of the half-disk, which keeps their cos(m theta) modes
BESSEL_PRIME_ZEROS = {1: 1.8411838, 2: 3.0542369, 0: 3.8317060}


@pytest.fixture(scope="module")
def half_disk():
    """The half-disk of diameter 20 (P1, cell size 0.5), its homogeneous branch over f in (0.78, 0.9)
    with its branch points, and the dof coordinates (serial)."""
    params = preset("fig3")
    domain = Domain(2, "half-disk", 20.0, None, 40, 1)
    model = spatial_model(params, domain, 0.78, GAMMA)
    stability = StabilitySolver(model.problem)
    branch = continuation(model.problem, "f", (0.78, 0.9), ContinuationSettings(step=0.02, max_step=0.05),
                          stability=stability, keep_event_states=True)
    stability.destroy()
    x = model.problem.u.function_space.tabulate_dof_coordinates()[:, :2]
    yield model, branch.branch_points, x
    for point in branch.branch_points:
        point.destroy()


def _inhomogeneous(branch) -> bool:
    # mean(1/zeta) = f with 1/(1 + eps) convex: a state whose smallest eps is not below the uniform
    # (1 - f)/f is the uniform one
    f = np.array([row["f"] for row in branch.rows])
    return bool(np.all(np.array([row["eps_min"] for row in branch.rows]) < 0.99 * (1 - f) / f))


def _centroid(model, top: float) -> float:
    """x of the centroid of top - u (weighting the dense side, where zeta - 1 is small), integrated."""
    import ufl

    from bifurcation import _compat

    u = model.problem.u
    dx = ufl.dx(domain=u.function_space.mesh, metadata={"quadrature_degree": 4})
    x = ufl.SpatialCoordinate(u.function_space.mesh)
    moment, mass = (_compat.assemble_scalar(_compat.compile_form(form)) for form in ((top - u) * x[0] * dx, (top - u) * dx))
    return moment / mass


def test_half_disk_wall_cluster_is_a_subcritical_pitchfork_of_mirror_images(half_disk):
    model, points, x = half_disk
    a = model.domain.length / 2
    first = points[0]
    k = mode_wavenumber(model, first.modes[0].u)
    # P1 at 0.5: k within 2e-3 of j'_{1,1}/a (measured 4e-4), the next mode (m = 2) 66% above it
    error = k * a / BESSEL_PRIME_ZEROS[1] - 1
    assert first.multiplicity == 1 and first.kind == "pitchfork" and abs(error) < 2e-3, (first.kind, k)
    plus, minus = ps.follow(model, first, (0.6, 0.97), stability=False, keep_states=True)
    for branch in (plus, minus):
        assert branch.switched.leaves == -1 and len(branch.folds) == 1 and _inhomogeneous(branch)
        assert branch.branch.stop_reason == "parameter bound" and branch.rows[-1]["f"] == 0.97
        assert branch.folds[0]["f"] < first.value - 0.03
    # x -> -x maps one half onto the other: the cluster at opposite ends of the diameter, the same
    # fold and the same p on the stable stretch. The gmsh mesh is not mirror symmetric: its
    # asymmetry is a part of the discretisation error, bounded here by a tenth of the error the same
    # mesh makes in k. Measured, relative: 8e-7 (fold f), 2e-6 (fold p), 2.5e-6 (p at f = 0.9),
    # 1e-5 (the cluster's centroid), against 4e-4 in k; at cell size 2/3 the asymmetries are 4 to 9
    # times larger and k's error 1.7 times, still within the bound; the fold itself moves by 4e-4
    # in p between cell sizes 0.5 and 0.25.
    bound = 0.1 * abs(error)
    assert abs(plus.folds[0]["f"] / minus.folds[0]["f"] - 1) < bound
    assert abs(plus.folds[0]["p"] / minus.folds[0]["p"] - 1) < bound
    centres = []
    for f in (0.85, 0.9, 0.95):
        pressures = []
        for branch in (plus, minus):
            ps.state_at(model, branch, f)
            pressures.append(ps.coexistence(model)["p"])
            u = model.problem.u.x.array
            dense = int(np.argmin(u))
            assert np.hypot(*x[dense]) > 0.95 * a  # at the wall
            centres.append(_centroid(model, u.max()))
        assert abs(pressures[0] / pressures[1] - 1) < bound
    centres = np.array(centres).reshape(-1, 2)
    assert np.all(np.abs(centres) > 0.2 * a) and np.all(np.abs(centres.sum(axis=1)) < bound * a)
    for branch in (plus, minus):
        branch.destroy()


def test_half_disk_axisymmetric_branch_point_has_a_centre_and_a_ring_half(half_disk):
    model, points, x = half_disk
    a = model.domain.length / 2
    ks = [mode_wavenumber(model, point.modes[0].u) * a for point in points]
    # m = 0 is not the first: m = 1 and m = 2 come before it (their j' are smaller)
    (at,) = [i for i, k in enumerate(ks) if abs(k / BESSEL_PRIME_ZEROS[0] - 1) < 5e-3]
    assert at >= 2 and abs(ks[1] / BESSEL_PRIME_ZEROS[2] - 1) < 5e-3
    point = points[at]
    # no symmetry maps u to -u in the m = 0 mode (int J_0^3 r dr != 0): a transcritical-like branch point
    assert point.kind == "branch_point" and point.multiplicity == 1
    halves = ps.follow(model, point, (0.6, 0.97), stability=False, keep_states=True)
    r = np.hypot(x[:, 0], x[:, 1])
    centre, wall = r < 0.25 * a, r > 0.75 * a
    where = []
    for branch in halves:
        assert branch.switched.error is None and _inhomogeneous(branch)
        # where the dense phase (small zeta - 1) is, at every point of the half
        dense_centre = [float(state.u.getArray(readonly=True)[centre].mean()
                              - state.u.getArray(readonly=True)[wall].mean()) < 0 for state in branch.states]
        assert len(set(dense_centre)) == 1
        where.append(dense_centre[0])
    assert sorted(where) == [False, True]
    # not mirror images: the two halves leave differently and differ in p
    ps.state_at(model, halves[0], 0.9)
    p0 = ps.coexistence(model)["p"]
    ps.state_at(model, halves[1], 0.9)
    assert abs(ps.coexistence(model)["p"] / p0 - 1) > 1e-2
    for branch in halves:
        branch.destroy()
