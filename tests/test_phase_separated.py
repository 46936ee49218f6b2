"""Phase-separated branches of the 1D spatial model (forms.phase_separated), checked against the
area rule (forms.area_rule.binodal): a second, independent way to the coexisting P* and f_gas."""
import numpy as np
import pytest

from bifurcation.eigen import StabilitySolver
from bifurcation.switching import SwitchSettings
from forms import phase_separated as ps
from forms.area_rule import binodal
from forms.parameters import preset
from forms.spatial import Domain, spatial_model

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
    branches = ps.follow(model, point, (0.5, 0.97))
    star = binodal(params, GAMMA)
    assert [b.switched.sign for b in branches] == [1, -1]
    for b in branches:
        assert b.branch.stop_reason == "parameter bound" and b.rows[-1]["f"] == 0.97
        assert b.switched.leaves == -1  # subcritical: the branch leaves towards smaller f
        f = np.array([row["f"] for row in b.rows])
        contrast = np.array([point.observables["eps_max"] / point.observables["eps_min"] for point in b.branch.points])
        assert b.contrast == contrast.min() > 1.05  # never back on the homogeneous branch
        assert contrast[-1] > 1e50  # the cluster's core at close packing: eps_min ~ 1e-57
        (fold,) = b.folds
        assert f.min() == pytest.approx(fold["f"], abs=1e-3) and fold["f"] < star.f_gas[0] + 0.05
        # one unstable mode from the branch point to the fold, where the branch gains stability, and
        # none after it but at a few points where the eigen-solve returns a spurious positive
        # eigenvalue of order one (see ConfirmedStability): those are not asserted on
        counts = np.array([row["n_unstable"] for row in b.rows])
        index = int(np.argmin(f))
        first = b.stability_changes[0]
        assert first["kind"] == "fold" and (first["n_unstable_before"], first["n_unstable_after"]) == (1, 0)
        assert not any(c["kind"] == "fold" for c in b.stability_changes[1:])
        assert np.all(counts[:index - 1] == 1)
        assert np.mean(counts[index + 1:] == 0) > 0.95
        # on the stable stretch the pressure is the coexistence pressure of the area rule
        stable = (np.arange(len(f)) > index) & (f > 0.75) & (f < 0.9)
        p = np.array([row["p"] for row in b.rows])[stable]
        assert np.all(np.abs(p / star.P[0] - 1) < 1e-4)
    plus, minus = branches
    # mirror images (cluster at x = 0 or at x = L): the same fold
    assert abs(plus.folds[0]["f"] - minus.folds[0]["f"]) < 1e-9
    assert abs(plus.folds[0]["p"] - minus.folds[0]["p"]) < 1e-7


def _errors_at(params, length, f=0.8):
    """P and f_gas at filling f on the stable phase-separated branch, and their errors against the
    area rule: P1 at 4, 8 and 16 cells per diameter, P2 at 4, 8 and 16, each by Newton from the
    4-cell P1 state carried to the finer mesh."""
    star = binodal(params, GAMMA)
    coarse, point = _branch_point(params, length, int(4 * length))
    (branch,) = ps.follow(coarse, point, (0.5, 0.85), stability=False, keep_states=True,
                          switch_settings=SwitchSettings(amplitude=0.025, signs=(1,)))
    state = ps.state_at(coarse, branch, f)
    values, errors = {}, {}
    for degree in (1, 2):
        for per_diameter in (4, 8, 16):
            fine = spatial_model(params, Domain(1, "interval", length, None, int(per_diameter * length), degree), f, GAMMA)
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


@pytest.mark.parametrize("R", [pytest.param(0.0885, marks=pytest.mark.mpi), 0.0])
def test_pde_reproduces_the_area_rule_at_the_elements_rate(R):
    values, errors = _errors_at(preset("fig3", R=R), 200.0)
    assert np.all(np.abs(_rates(values, 1) - 2) < 0.2)  # P1: h^2
    assert np.all(np.abs(_rates(values, 2) - 4) < 0.5)  # P2: h^4
    assert np.all(errors[1, 8] < 1e-3)
    if R:
        assert np.all(errors[2, 8] < 1e-5)
        assert np.all(errors[1, 16] < errors[1, 8] / 3.5)  # the error itself falls, not only the differences
    else:
        # Without inelastic loss the domain's finite size shows at L = 200: P is 6e-6 and f_gas 8e-4
        # below the area rule on every mesh and degree (the differences between meshes are ~1e-9)
        assert errors[2, 8][0] < 1e-5
        finite_size = values[2, 16] - values[2, 8]
        assert np.all(np.abs(finite_size) < 1e-8) and 5e-4 < errors[2, 16][1] < 1e-3
