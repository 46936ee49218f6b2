"""The coarsening rate of two-front states (studies/coarsening.py): the centred cluster's slide
decays like exp(-d/xi) with the gas decay length of the area rule, resolved above the floor and
converging at P1's order under mesh refinement."""
import math

import numpy as np
import pytest

from forms import phase_separated as ps
from forms.parameters import preset
from studies import coarsening

LENGTHS = (40.0, 55.0, 70.0)  # d = 25.4 to 43.3: 5.9 e-folds of lambda


@pytest.fixture(scope="module")
def params():
    return preset("fig3")


@pytest.fixture(scope="module")
def rows(params):
    """The centred-cluster states at LENGTHS (4 cells per diameter), computed once."""
    return [coarsening.analysed(params, length) for length in LENGTHS]


@pytest.fixture(scope="module")
def refined(params, rows):
    return coarsening.refined(params, rows[0])


def test_crossings_of_a_piecewise_linear_profile_are_exact():
    x = np.linspace(0.0, 10.0, 11)
    y = np.abs(x - 5.0)  # crosses 2.5 at x = 2.5 and 7.5, between dofs
    assert np.allclose(coarsening.crossings(x, y, 2.5), [2.5, 7.5])


def test_fit_recovers_the_decay_length_of_an_exact_exponential():
    rows = [{"d": d, "lambda": 3.0 * math.exp(-d / 2.5)} for d in (10.0, 20.0, 35.0)]
    fit = coarsening.fitted(rows)
    assert fit["xi_fit"] == pytest.approx(2.5, rel=1e-12) and fit["a"] == pytest.approx(math.log(3.0), rel=1e-12)
    assert fit["e_folds"] == pytest.approx(10.0, rel=1e-12)


def test_each_state_is_a_centred_cluster_with_one_unstable_mode_above_its_floor(rows):
    for row in rows:
        assert row["gas_at_walls"] and not row["flip"]
        assert row["n_unstable"] == 1 and not row["marginal"]
        assert row["lambda"] > 1e3 * row["floor"] > 0
        assert row["lambda_next"] < 0  # the rest of the spectrum is stable: Morse index one
        # the profile's gas width and the lever rule's differ by the fronts' shape, a few xi at most
        assert abs(row["d"] - row["d_lever"]) < row["L"] * 0.05


def test_the_fitted_decay_length_is_the_gas_decay_length_over_three_e_folds(params, rows):
    fit = coarsening.fitted(rows)
    assert fit["e_folds"] >= 3.0
    xi = ps.gas_decay_length(params, coarsening.GAMMA)
    assert fit["xi_fit"] == pytest.approx(xi, rel=0.05)
    assert fit["max_residual"] < 0.05  # the three points lie on one exponential
    # the prefactor's slow drift fades with d: the longer pair's local decay length is the closer
    shorter, longer = (abs(local - xi) for local in coarsening.local_decay_lengths(rows))
    assert longer < shorter


def test_lambda_converges_at_second_order_under_refinement(rows, refined):
    # P1: the rate's error falls like h^2, so successive changes 4 -> 8 -> 16 cells per diameter
    # shrink by 4; the 4-cell rate is then within a percent of the converged one
    assert 1.8 < refined["observed_order"] < 2.2
    assert refined["refinement_change"] < 1e-2
    assert refined["lambda_8"] > 0 and refined["lambda_16"] > 0
