"""Hard cases of the 0D solvers (homogeneous states, spinodal, binodal), each checked by something
other than the code's own output: the residuals of the paper's Eqs. (4)-(5) and of Phi = 0
evaluated term by term in mpmath (tests/reference.py), the gas at coexistence being a
homogeneous state at P*, and the analytic limits of the model.

The limits used:
* near Gamma_1 (and in a dilute gas) collisions are rare: Eq. (4) gives E_v -> E_g and Eq. (5)
  balances the plate's loss bbar T/sqrt(E_g) against the transfer c sqrt(T)/lambda theta E_g,
  so sqrt(T) = c theta E_g^(3/2)/(bbar lambda): T, hence every pressure, scales as E_g^3, and
  the coexisting f_gas tends to a limit of its own;
* in a dilute gas lambda ~ 1/(sqrt(8) n), so T ~ n^2 and p ~ n T ~ f^3;
* with R = 0 next to close packing collisions are frequent and hold T at theta E_g;
* the binodal and spinodal reach close packing like (Gamma_c - Gamma)^2 (docs/results.md),
  and there is neither above Gamma_c;
* the density-gradient flux enters F, not Phi: it leaves the spinodal unchanged.
"""
import math

import mpmath as mp
import numpy as np
import pytest

from bifurcation.errors import ConvergenceError, InputError
from forms import closures as cl
from forms.area_rule import binodal
from forms.homogeneous import homogeneous_state, spinodal
from forms.parameters import ModelParameters, preset
from forms.phase_diagram import critical_point
from reference import PaperModel, relative_residual

FIG3 = preset("fig3")
GAMMA_C = critical_point(FIG3).gamma


def reference_residual(params, state) -> float:
    """Largest relative residual of Eqs. (4) and (5) at the state's (zeta, T_h, E_v), in mpmath
    with enough digits that zeta = 1 + eps holds even at eps = 1e-100."""
    worst = 0.0
    with mp.workdps(150):
        for index in np.ndindex(np.shape(state.p)):
            model = PaperModel(params, float(state.gamma[index]))
            zeta = 1 + mp.mpf(float(1 / state.f[index] - 1)) if state.f[index] < 0.5 else 1 / mp.mpf(float(state.f[index]))
            T, E = mp.mpf(float(state.T_h[index])), mp.mpf(float(state.E_v[index]))
            worst = max(worst, relative_residual(model.eq4_terms(zeta, T, E)), relative_residual(model.eq5_terms(zeta, T, E)))
    return float(worst)


def reference_source(params, gamma, eps, P) -> float:
    """Phi(1 + eps; P) relative to its largest term (loss or gain), in mpmath."""
    with mp.workdps(150):
        model = PaperModel(params, gamma)
        zeta, P = 1 + mp.mpf(float(eps)), mp.mpf(float(P))
        n, lam, T = model.density(zeta), model.mean_free_path(zeta), model.temperature(zeta, P)
        s = model.sqrt_energy(zeta, P)
        terms = [model.p.R * T**1.5 / lam, model.p.bbar * T / s, model.p.bbar * (s - mp.sqrt(model.E_g))]
        return float(abs(mp.fsum(terms)) / max(abs(t) for t in terms))


def _check_binodal(params, gamma, area_tolerance=1e-8):
    """The binodal at gamma, checked: the gas is a homogeneous state at P*, Phi(zeta_g; P*) = 0
    by the reference, the area vanishes, and the gas lies on the dilute side of the spinodal."""
    b = binodal(params, gamma)
    assert b.exists.all()
    assert np.all(np.isfinite([b.P, b.f_gas, b.eps_gas, b.area_residual, b.error]))
    gas = homogeneous_state(params, gamma=gamma, eps=b.eps_gas)
    assert float(gas.p[0]) == pytest.approx(float(b.P[0]), rel=1e-9)
    assert reference_source(params, gamma, b.eps_gas[0], b.P[0]) < 1e-9
    assert b.area_residual[0] < area_tolerance
    assert b.eps_gas[0] > spinodal(params, gamma).eps[0]  # the gas is on the dilute side of the spinodal
    return b


@pytest.mark.parametrize("offset", [1e-9, 1e-6])
def test_just_above_the_detachment_threshold(offset):
    gamma = FIG3.gamma1 + offset
    f = np.array([1e-4, 0.3, 0.9, 1 - 1e-9])
    state = homogeneous_state(FIG3, f, gamma)
    assert np.all(state.residual < 1e-12) and reference_residual(FIG3, state) < 1e-12
    # Rare collisions: sqrt(T) = c theta E_g^(3/2)/(bbar lambda) up to relative corrections of
    # the order of the collision rate, which vanishes with Gamma - Gamma_1.
    k = cl.Coefficients.from_parameters(FIG3, gamma)
    eps = (1 - f) / f
    E_g = float(k.sqrt_Eg) ** 2
    theta = (eps / (1 + eps)) ** float(k.delta)
    rare = (FIG3.c * theta * E_g**1.5 / (FIG3.bbar * cl.mean_free_path(eps))) ** 2
    assert np.max(np.abs(state.T_h / rare - 1)) < 1e3 * offset
    _check_binodal(FIG3, gamma)


def test_near_the_threshold_pressures_scale_as_the_cube_of_the_bouncing_energy():
    low, high = (_check_binodal(FIG3, FIG3.gamma1 + offset) for offset in (1e-9, 1e-6))
    energy_ratio = float(cl.bouncing_energy(FIG3.gamma1 + 1e-6, FIG3.gamma1, FIG3.alpha)
                         / cl.bouncing_energy(FIG3.gamma1 + 1e-9, FIG3.gamma1, FIG3.alpha))
    assert float(high.P[0] / low.P[0]) == pytest.approx(energy_ratio**3, rel=1e-4)
    assert float(high.f_gas[0]) == pytest.approx(float(low.f_gas[0]), rel=1e-5)


@pytest.mark.parametrize("offset", [1e-6, 1e-7])
def test_within_a_millionth_below_the_critical_point(offset):
    b = _check_binodal(FIG3, GAMMA_C - offset, area_tolerance=1e-7)
    s = spinodal(FIG3, GAMMA_C - offset)
    assert 0 < b.eps_gas[0] < 1e-11 and s.eps[0] < b.eps_gas[0]
    # Both reach close packing like (Gamma_c - Gamma)^2: a tenth of the distance, a hundredth of eps.
    closer = binodal(FIG3, GAMMA_C - offset / 10)
    assert float(b.eps_gas[0] / closer.eps_gas[0]) == pytest.approx(100, rel=0.02)


def test_within_a_millionth_above_the_critical_point_there_is_neither():
    gamma = GAMMA_C + 1e-6
    assert not spinodal(FIG3, gamma).exists[0] and not binodal(FIG3, gamma).exists[0]
    # ... and the homogeneous gas is stable at every f: p rises all the way to close packing.
    f = 1 / (1 + np.geomspace(1e4, 1e-12, 60))
    assert np.all(np.diff(homogeneous_state(FIG3, f, gamma).p) > 0)


@pytest.mark.parametrize("f", [1e-4, 1 - 1e-9])
@pytest.mark.parametrize("name", ["fig1", "fig2", "fig3"])
def test_extreme_filling_fractions(name, f):
    params = preset(name)
    gamma = np.array([params.gamma1 + 1e-6, 0.9, 3.0, 10.0])
    state = homogeneous_state(params, f, gamma)
    assert np.all(np.isfinite(state.p)) and np.all(state.residual < 1e-12)
    assert reference_residual(params, state) < 1e-12


def test_dilute_pressure_falls_as_the_cube_of_f():
    f = np.array([1e-4, 1e-5])
    p = homogeneous_state(FIG3, f).p
    assert math.log(p[0] / p[1]) / math.log(10) == pytest.approx(3.0, abs=1e-3)


@pytest.mark.parametrize("eps", [1e-6, 1e-9, 1e-30, 1e-100])
def test_elastic_gas_near_close_packing_at_gamma_10(eps):
    params = preset("fig3", R=0.0, gamma=10.0)
    state = homogeneous_state(params, eps=eps)
    assert np.isfinite(state.p[()]) and state.residual[()] < 1e-12
    with mp.workdps(150):
        model = PaperModel(params)
        zeta = 1 + mp.mpf(eps)
        T, E = mp.mpf(float(state.T_h)), mp.mpf(float(state.E_v))
        assert float(max(relative_residual(model.eq4_terms(zeta, T, E)), relative_residual(model.eq5_terms(zeta, T, E)))) < 1e-12


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # the overflow is what is tested
def test_elastic_gas_closer_to_close_packing_than_doubles_hold_at_gamma_10():
    # eps = 1e-200 (reachable only through eps=, f would be 1.0): the collision terms overflow.
    # Either a state that meets its tolerance or the documented error, never a silent answer.
    params = preset("fig3", R=0.0, gamma=10.0)
    try:
        state = homogeneous_state(params, eps=1e-200)
    except (InputError, ConvergenceError) as error:
        assert "f = 1.0, gamma = 10.0" in str(error)
    else:
        assert np.isfinite(state.p[()]) and state.residual[()] < 1e-10


def test_elastic_gas_is_held_at_theta_e_g_where_collisions_dominate():
    # 1/2 < delta = delta0/Gamma^2 < 2 (Gamma = 1): collisions outgrow the plate towards f = 1.
    params = preset("fig3", R=0.0, gamma=1.0)
    gaps = []
    for eps in (1e-6, 1e-12, 1e-30):
        state = homogeneous_state(params, eps=eps)
        with mp.workdps(60):
            model = PaperModel(params)
            gaps.append(float(abs(mp.mpf(float(state.T_h)) / (model.theta(1 + mp.mpf(eps)) * model.E_g) - 1)))
    assert gaps[0] < 1e-3 and gaps[2] < 1e-10 and gaps[0] > gaps[1] > gaps[2]


def test_density_gradient_flux_moves_the_binodal_not_the_spinodal():
    flux = preset("fig3", gradient_flux=True)
    gamma = np.array([0.7, 0.9, 1.1])
    assert np.array_equal(spinodal(flux, gamma).f, spinodal(FIG3, gamma).f)  # Phi does not see the flux
    with_flux = [_check_binodal(flux, g) for g in gamma]
    without = binodal(FIG3, gamma)
    assert all(abs(b.P[0] / P - 1) > 1e-6 for b, P in zip(with_flux, without.P))


def test_density_gradient_flux_area_by_an_independent_quadrature():
    flux = preset("fig3", gradient_flux=True)
    b = binodal(flux, 0.9)
    with mp.workdps(40):
        model = PaperModel(flux, 0.9)
        P, eps_g = mp.mpf(float(b.P[0])), mp.mpf(float(b.eps_gas[0]))
        integrand = lambda eps: model.flux_coefficient(1 + eps, P) * model.source(1 + eps, P)
        # F Phi is finite at eps = 0: leaving out (0, 1e-25) changes W by ~1e-25 of the scale.
        W = mp.quad(integrand, [mp.mpf("1e-25"), eps_g])
        scale = mp.quad(lambda eps: abs(integrand(eps)), [mp.mpf("1e-25"), eps_g])
    assert float(abs(W) / scale) < 1e-9


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_dilute_gas_with_a_large_delta():
    params = ModelParameters(gamma1=0.0, gamma=0.1, bbar=1.0, delta0=1.0, R=0.0, alpha=0.5)  # delta = 100
    state = homogeneous_state(params, 1e-4)
    assert state.residual[()] < 1e-12 and reference_residual(params, state) < 1e-12


def test_a_coexisting_gas_beyond_the_dilute_bound_is_named_as_such():
    # delta = 75: the gas binodal lies below f = 1e-4, where the search stops; one line says so.
    params = ModelParameters(gamma=1.0314822478358463, gamma1=0.9998594712341624, bbar=0.043229905681089933,
                             delta0=79.43282347242814, R=1.0000002744895709, alpha=0.4349426552574499,
                             c=10.457698440484904, a1=0.0, sigma=72.68939194542621, gradient_flux=True)
    assert spinodal(params).exists[0]
    with pytest.raises(ConvergenceError) as error:
        binodal(params)
    assert "gamma = 1.0314822478358463" in str(error.value) and "more dilute than f = 1e-4" in str(error.value)
