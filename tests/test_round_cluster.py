"""A round cluster in the centre of a disk (forms.round_cluster): its pressure exceeds the area
rule's P* by an amount that falls like 1/radius, and extrapolates to P* (the flat front)."""

import numpy as np
import pytest

from forms.area_rule import binodal
from forms.parameters import preset
from bifurcation.linear_solvers import LinearSolverSettings
from forms.round_cluster import centred_cluster, curvature_fit, equimolar_radius, fit_window
from forms.phase_separated import gas_decay_length

GAMMA = 0.9


def test_equimolar_radius_is_the_lever_rule_for_a_close_packed_disk():
    # a close-packed disk of radius R in a gas at f_gas on a disk of radius a: mean filling
    a, R, f_gas = 40.0, 13.0, 0.66
    f = (R**2 * 1.0 + (a**2 - R**2) * f_gas) / a**2
    assert equimolar_radius(a, f, f_gas) == pytest.approx(R, rel=1e-14)


def test_curvature_fit_recovers_a_known_law():
    R = np.linspace(10.0, 30.0, 12)
    fit = curvature_fit(R, 2.4 + 1.7 / R - 3.0 / R**2, 2.4)
    assert abs(fit["P_inf_minus_P_star"]) < 1e-12 and fit["coefficients"] == pytest.approx([1.7, -3.0], rel=1e-9)
    assert fit["P_inf_sampling_spread"] < 1e-12
    assert curvature_fit(R[:7], 2.4 + 1.7 / R[:7], 2.4)["P_inf_sampling_spread"] is None  # a half of 3 points


def test_curvature_fits_sampling_spread_is_the_order_of_the_error_a_ripple_makes_and_misses_a_smooth_term():
    R = np.linspace(14.0, 24.5, 31)  # the D = 80 window's radii and count
    law = 2.4 + 1.7 / R - 3.0 / R**2
    for period in (0.37, 0.5, 1.0, 2.3):  # a ripple of 1e-5 in P with the front's position
        for phase in (0.0, 1.0, 2.0):
            fit = curvature_fit(R, law + 1e-5 * np.sin(2 * np.pi * R / period + phase), 2.4)
            error = abs(fit["P_inf_minus_P_star"])
            assert 1e-6 < error < 1e-4 and 0.3 * error < fit["P_inf_sampling_spread"] < 30 * error
    smooth = curvature_fit(R, law + 5.0 / R**3, 2.4)  # a term beyond the law: both halves move alike
    assert smooth["P_inf_minus_P_star"] > 5e-4 and smooth["P_inf_sampling_spread"] < 0.05 * smooth["P_inf_minus_P_star"]


@pytest.fixture(scope="module")
def cluster():
    params = preset("fig3")
    star = binodal(params, GAMMA)
    xi = gas_decay_length(params, GAMMA)
    # up to f = 0.85, not 0.97: the fit window's clusters (a gap of 5 xi to the wall) lie below f = 0.81,
    # and the points, folds and window below 0.85 are those of the run to 0.97, at two thirds of its cost
    result = centred_cluster(params, 80.0, 160, 1, GAMMA, radius=20.0, max_steps=80, bounds=(0.5, 0.85))
    return result, float(star.P[0]), xi


def test_the_centred_cluster_branch_is_a_dense_round_core_in_a_gas(cluster):
    result, _, _ = cluster
    formed = [row for row in result.rows if row["eps_centre"] < 1e-6]
    assert len(formed) > 10
    for row in formed:
        # the densest point is the centre, and the state is far from homogeneous
        assert row["eps_centre"] <= (1 + 1e-9) * row["eps_min"]
        assert 1.0 / (1.0 + row["eps_min"]) > 0.999999 and (1.0 - row["f_gas"]) / row["f_gas"] > 1e5 * row["eps_min"]
    # shrinking, the cluster meets the fold of the smallest cluster that coexists with its gas
    assert result.folds


def test_pressure_exceeds_the_area_rule_like_one_over_the_radius_and_extrapolates_to_it(cluster):
    result, P_star, xi = cluster
    a = result.domain.length / 2
    # a close-packed core, and room for the gas to reach its plateau before the wall
    window = sorted(fit_window(result.rows, a, xi), key=lambda row: row["R_c"])
    R = np.array([row["R_c"] for row in window])
    excess = np.array([row["p"] for row in window]) - P_star
    assert len(R) >= 6 and R[-1] > 1.5 * R[0]
    # a curved front needs a higher pressure, and less so the flatter it is
    assert np.all(excess > 0) and np.all(np.diff(excess) < 0)
    # first order in the curvature: (P - P*) R_c nearly constant over the window
    product = excess * R
    assert np.ptp(product) < 0.15 * product.mean()
    # and the flat-front limit is the area rule: the extrapolation removes most of the excess
    fit = curvature_fit(R, excess + P_star, P_star)
    assert abs(fit["P_inf_minus_P_star"]) < 0.1 * excess.min()
    assert fit["coefficients"][0] > 0


@pytest.mark.mpi
def test_a_centred_cluster_is_entered_and_continued_on_every_rank_count():
    # the guess is built from each rank's own dofs and the centre found across ranks: the same
    # packed centred cluster, above P*, whatever the partition
    params = preset("fig3")
    result = centred_cluster(params, 80.0, 160, 1, GAMMA, radius=20.0, max_steps=3)
    P_star = float(binodal(params, GAMMA).P[0])
    assert len(result.rows) >= 6
    for row in result.rows:
        assert row["eps_centre"] <= (1 + 1e-9) * row["eps_min"] < 1e-6 and row["p"] > P_star


def test_a_reused_factorisation_follows_the_same_branch_with_fewer_factorisations(cluster):
    # the corrector keeping its factorisation (GMRES on the current matrix) against the module's
    # branch, factorised at every iterate: the same points to round-off, a fraction of the
    # factorisations (the solver under MPI: tests/test_linear_solvers.py)
    direct, _, _ = cluster
    reused = centred_cluster(preset("fig3"), 80.0, 160, 1, GAMMA, radius=20.0, max_steps=6, bounds=(0.5, 0.85),
                             linear_solver=LinearSolverSettings(reuse_factor=True, reuse_budget=16))
    assert len(reused.rows) >= 12
    for row in reused.rows:
        same = [other for other in direct.rows if abs(other["f"] - row["f"]) < 1e-9]
        assert len(same) == 1 and abs(same[0]["p"] - row["p"]) < 1e-9 * row["p"]
    assert reused.counts["reused_solves"] > 0 and "reused_solves" not in direct.counts
    assert direct.counts["factorisations"] == direct.counts["factor"]
    assert reused.counts["factorisations"] < 0.6 * reused.counts["factor"]
