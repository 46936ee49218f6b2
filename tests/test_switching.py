"""Branch switching (bifurcation.switching) on steady Cahn-Hilliard with a mass constraint, where
the pitchfork's location, direction and amplitude are known from the normal form (cahn_hilliard.py)."""
import math

import numpy as np
import pytest

from bifurcation.continuation import ContinuationSettings, continuation
from bifurcation.eigen import StabilitySolver
from bifurcation.switching import SwitchSettings, switch
from cahn_hilliard import amplitude_slope, cahn_hilliard, critical_mass

LENGTH, CELLS, DEGREE = 1.0, 200, 2  # P2: the discrete branch point is the analytic one to ~1e-10


def _switched(m_c: float, weighted: bool, amplitude: float = 0.01):
    eps = math.sqrt(1 - 3 * m_c**2) * LENGTH / math.pi
    assert abs(critical_mass(eps, LENGTH) - m_c) < 1e-15
    bounds = (m_c - 0.02, m_c + 0.01)  # each switched branch ends on one of them
    problem = cahn_hilliard(CELLS, eps, bounds[0], LENGTH, DEGREE, weighted)
    stability = StabilitySolver(problem)
    homogeneous = continuation(problem, "m", bounds, ContinuationSettings(step=0.02, max_step=0.02),
                               stability=stability, keep_event_states=True)
    point = homogeneous.branch_points[0]
    assert point.kind == "pitchfork" and point.multiplicity == 1
    settings = ContinuationSettings(step=0.01, max_step=0.01, max_steps=40)
    branches = switch(problem, point, bounds, settings, SwitchSettings(amplitude=amplitude), stability=stability)
    stability.destroy()
    return point, branches


def _fit(branch, count=6, name="a1"):
    """m against a1^2 near the branch point (smooth there, unlike a1 against m), cubic:
    (m at a1 = 0, d(a1^2)/dm there)."""
    m, a1 = branch.values("m")[:count], branch.values(name)[:count]
    c = np.polyfit(a1**2, m, 3)
    return c[-1], 1 / c[-2]


def _check_halves(point, branches, amplitude, leaves, n_unstable):
    assert [b.sign for b in branches] == [1, -1]
    for b in branches:
        assert b.departure > 0.99 and b.amplitude == amplitude and b.leaves == leaves
        assert b.attempts[-1].outcome == "accepted"
        m = b.branch.values("m")
        assert np.all(np.sign(np.diff(m)) == leaves)  # away from the branch point, monotonically
        # off the homogeneous branch from the first point on, and growing: |a1| ~ sqrt(|m - m_c|)
        a1 = np.abs(b.branch.values("a1"))
        assert a1[0] > 0.5 * amplitude and np.all(np.diff(a1) > 0)
        assert [p.stability["n_unstable"] for p in b.branch.points] == [n_unstable] * len(m)
        assert b.branch.stop_reason == "parameter bound"
    plus, minus = (b.branch.points[-1] for b in branches)
    # mirror images at the same m (the bound), u(x) -> u(L - x): the cos(pi x/L) coefficient changes
    # sign, the cos(2 pi x/L) one does not
    assert plus.parameters["m"] == minus.parameters["m"]
    assert abs(plus.functionals["a1"] + minus.functionals["a1"]) < 1e-9
    assert abs(plus.functionals["a2"] - minus.functionals["a2"]) < 1e-9
    assert abs(plus.functionals["a2"]) > 1e-3


# symmetric (the unstable count by inertia) and weighted (by the eigenvalue window)
@pytest.mark.mpi
@pytest.mark.parametrize("weighted", [False, True])
def test_supercritical_pitchfork_both_halves_stable_forwards_with_the_normal_form_amplitude(weighted):
    m_c = -0.3  # m_c^2 < 1/5: supercritical
    point, branches = _switched(m_c, weighted)
    _check_halves(point, branches, 0.01, leaves=1, n_unstable=0)
    for b in branches:
        root, slope = _fit(b.branch)
        assert abs(root - m_c) < 1e-8  # the new branch leaves the analytic branch point
        assert abs(slope / amplitude_slope(m_c) - 1) < 1e-4
        assert b.curvature > 0


@pytest.mark.mpi
@pytest.mark.parametrize("weighted", [False, True])
def test_subcritical_pitchfork_leaves_backwards_unstable(weighted):
    m_c = -0.55  # m_c^2 > 1/5: subcritical
    point, branches = _switched(m_c, weighted)
    _check_halves(point, branches, 0.01, leaves=-1, n_unstable=1)
    for b in branches:
        root, slope = _fit(b.branch)
        assert abs(root - m_c) < 1e-8
        assert abs(slope / amplitude_slope(m_c) - 1) < 1e-4
        assert b.curvature < 0


def test_a_too_large_amplitude_is_shrunk_until_the_corrector_lands_on_the_new_branch():
    m_c = -0.55
    point, branches = _switched(m_c, False, amplitude=1.0)
    for b in branches:
        outcomes = [attempt.outcome for attempt in b.attempts]
        assert outcomes[-1] == "accepted" and len(outcomes) > 1 and b.amplitude < 1.0
        assert all(outcome.startswith(("corrector failed", "beyond the parameter bounds")) for outcome in outcomes[:-1])
        assert [a.amplitude for a in b.attempts] == [2.0**-k for k in range(len(outcomes))]
        # the first point is on the subcritical branch: m - m_c = a1^2 / (d(a1^2)/dm), to higher order
        first = b.branch.points[0]
        predicted = first.functionals["a1"] ** 2 / amplitude_slope(m_c)
        assert b.leaves == -1 and abs((first.parameters["m"] - m_c) / predicted - 1) < 0.05


@pytest.mark.mpi
def test_double_kernel_of_a_square_gives_the_stripes_and_the_mixed_branches():
    from cahn_hilliard import cahn_hilliard_square

    m_c = -0.3
    eps = math.sqrt(1 - 3 * m_c**2) / math.pi  # (pi/L)^2 eps^2 = 1 - 3 m^2 for both cos(pi x) and cos(pi y)
    bounds = (m_c - 0.02, m_c + 0.01)
    problem = cahn_hilliard_square(16, eps, bounds[0])
    stability = StabilitySolver(problem)
    point = continuation(problem, "m", bounds, ContinuationSettings(step=0.01, max_step=0.01), stability=stability,
                         keep_event_states=True).branch_points[0]
    assert point.multiplicity == 2 and (point.count_before, point.count_after) == (0, 2)
    branches = switch(problem, point, bounds, ContinuationSettings(step=0.01, max_step=0.01, max_steps=40),
                      SwitchSettings(amplitude=0.01), stability=stability)
    stability.destroy()
    assert len(branches) == 8  # 2 modes, their sum and difference, both signs
    stripes, mixed = [], []
    for b in branches:
        assert b.branch.stop_reason == "parameter bound" and b.departure > 0.99
        last = b.branch.points[-1].functionals
        a, c = abs(last["a10"]), abs(last["a01"])
        assert max(a, c) > 0.1
        if min(a, c) < 1e-8 * max(a, c):
            stripes.append(b)
        else:
            assert abs(a - c) < 1e-8 * max(a, c)
            mixed.append(b)
    assert len(stripes) == 4 and len(mixed) == 4
    for b in stripes:
        # uniform in one direction: the 1D pitchfork, supercritical here, with its normal form (to
        # the P1 mesh's accuracy), leaving from the located branch point
        name = "a10" if abs(b.branch.points[-1].functionals["a10"]) > 0.1 else "a01"
        root, slope = _fit(b.branch, name=name)
        assert b.leaves == 1 and abs(root - point.value) < 1e-5
        assert abs(slope / amplitude_slope(root) - 1) < 0.02


def test_kernel_direction_has_one_sign_whatever_the_eigensolvers():
    # the eigenvector's sign is the solver's (it changes with the partition); the direction's must
    # not, or sign +1 names different halves on different rank counts
    from bifurcation.newton import LinearSystem
    from bifurcation.switching import kernel_directions

    m_c = 0.3
    eps = math.sqrt(1 - 3 * m_c**2) * LENGTH / math.pi
    problem = cahn_hilliard(CELLS, eps, m_c - 0.02, LENGTH, DEGREE, False)
    stability = StabilitySolver(problem)
    homogeneous = continuation(problem, "m", (m_c - 0.02, m_c + 0.01), ContinuationSettings(step=0.02, max_step=0.02),
                               stability=stability, keep_event_states=True)
    stability.destroy()
    point = homogeneous.branch_points[0]
    system = LinearSystem(problem, "m")
    (first,) = kernel_directions(system, point)
    for mode in point.modes:
        mode.u.scale(-1.0)
        mode.s = -mode.s
    (second,) = kernel_directions(system, point)
    values = first.u.getArray(readonly=True)
    assert np.array_equal(values, second.u.getArray(readonly=True))
    # cos(pi x/L) is largest in magnitude at both ends, a tie broken towards x = 0: positive there
    x = problem.u.function_space.tabulate_dof_coordinates()[: values.size, 0]
    assert values[np.argmin(x)] > 0 and values[np.argmax(x)] < 0
    for state in (first, second):
        state.destroy()
    system.destroy()
