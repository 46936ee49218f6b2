"""Phase-separated branches of the 1D spatial model (forms.phase_separated), checked against the
area rule (forms.area_rule.binodal): a second, independent way to the coexisting P* and f_gas."""
import numpy as np
import pytest

from bifurcation.eigen import StabilitySolver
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
