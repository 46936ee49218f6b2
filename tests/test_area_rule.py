"""Binodal, spinodal and critical point: second methods, limits and the paper's statements."""
import json
import subprocess
import sys

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq

from forms import closures as cl
from forms.area_rule import AreaRuleSettings, binodal
from forms.homogeneous import homogeneous_state, negative_compressibility, spinodal
from forms.parameters import ParameterError, preset
from forms.phase_diagram import critical_point, gamma_samples, phase_diagram

MODELS = {"R = 0.0885": {}, "R = 0": {"R": 0.0}, "gradient flux": {"gradient_flux": True}}
GAMMAS = np.array([0.61, 0.75, 0.9, 1.05, 1.12])


@pytest.mark.parametrize("changes", MODELS.values(), ids=MODELS.keys())
def test_quadrature_self_convergence(changes):
    params = preset("fig3", **changes)
    results = [binodal(params, GAMMAS, AreaRuleSettings(level=level)) for level in (3, 4, 6)]
    for coarse in results[:2]:
        assert np.all(np.abs(coarse.P / results[-1].P - 1) < 1e-10)
        assert np.all(np.abs(coarse.eps_gas / results[-1].eps_gas - 1) < 1e-10)
    assert np.all(results[1].error < 1e-10)  # the estimate it reports agrees


@pytest.mark.parametrize("changes", MODELS.values(), ids=MODELS.keys())
def test_area_vanishes_under_a_second_quadrature(changes):
    # Adaptive Gauss-Kronrod (QUADPACK) in w = sqrt(zeta - 1), split where Phi changes sign:
    # a different rule and a different variable from the tanh-sinh rule in zeta - 1.
    params = preset("fig3", **changes)
    result = binodal(params, GAMMAS)
    for gamma, P, eps_gas in zip(GAMMAS, result.P, result.eps_gas):
        k = cl.Coefficients.from_parameters(params, gamma)

        def integrand(w):
            return 2 * w * cl.flux_coefficient(w * w, P, k) * cl.source(w * w, P, k)

        w_gas = np.sqrt(eps_gas)
        # the unstable homogeneous state at the same P, where Phi changes sign inside the front
        w_turn = brentq(lambda w: cl.source(w * w, P, k), 1e-12 * w_gas, w_gas * (1 - 1e-9), xtol=1e-16)
        pieces = [quad(integrand, a, b, epsabs=0, epsrel=1.2e-14, limit=200)[0]
                  for a, b in ((0.0, w_turn), (w_turn, w_gas))]
        assert pieces[0] > 0 > pieces[1]
        assert abs(sum(pieces)) < 1e-10 * (abs(pieces[0]) + abs(pieces[1]))


def test_spinodal_is_the_pressure_maximum_to_1e12():
    params = preset("fig3")
    result = spinodal(params, GAMMAS)
    for gamma, f_s in zip(GAMMAS, result.f):
        # a second root finder: Brent on dp/df in f (negative_compressibility)
        (start, _), = negative_compressibility(params, gamma)
        assert abs(start - f_s) < 1e-12
        sides = homogeneous_state(params, [f_s - 1e-5, f_s + 1e-5], gamma).p
        assert np.all(sides < homogeneous_state(params, f_s, gamma).p)


@pytest.mark.parametrize("preset_name, R", [("fig3", 0.0885), ("fig3", 0.0), ("fig1", 0.0885)])
def test_critical_point_is_where_delta_is_one(preset_name, R):
    # Dominant balance at close packing (forms/phase_diagram.py): Gamma_c = sqrt(delta0),
    # p_c = 2 n_c E_g(Gamma_c)/(1 + R/c). The numerical location uses neither formula.
    params = preset(preset_name, R=R)
    crit = critical_point(params)
    gamma_c = np.sqrt(params.delta0)
    assert crit.gamma == pytest.approx(gamma_c, rel=1e-13)
    energy = 3.8 * gamma_c * (gamma_c - params.gamma1) / (0.1 + 4.45 * 0.01)
    assert crit.p == pytest.approx(2 * (2 / np.sqrt(3)) * energy / (1 + R / params.c), rel=1e-10)
    # ... and the spinodal and binodal pressures run into it.
    near = binodal(params, gamma_c - 1e-7)
    assert near.exists[0] and abs(near.P[0] / crit.p - 1) < 1e-4


def test_coexistence_only_between_gamma1_and_gamma_c():
    params = preset("fig3")
    gamma_c = np.sqrt(params.delta0)
    result = binodal(params, [0.6 + 1e-9, 0.9, gamma_c - 1e-6, gamma_c + 1e-9, 1.3, 3.0])
    assert result.exists.tolist() == [True, True, True, False, False, False]
    assert np.all(np.isnan(result.P[3:])) and np.all(np.isfinite(result.P[:3]))
    with pytest.raises(ParameterError, match="gamma1 = 0.6 < gamma"):
        binodal(params, 0.6)


def test_binodal_on_the_gas_side_and_meeting_the_spinodal():
    params = preset("fig3")
    gamma = gamma_samples(params, np.sqrt(params.delta0), 60)
    spin = spinodal(params, gamma)
    result = binodal(params, gamma, known_spinodal=spin)
    assert np.all(result.eps_gas > spin.eps)  # f_gas < f_spinodal everywhere, in digits that survive near f = 1
    assert result.eps_gas[-1] < 1e-11 and spin.eps[-1] < 1e-11  # both at close packing at Gamma_c - 1e-6


def test_paper_statements_threshold_grows_with_f_and_no_coexistence_below_f_c():
    diagram = phase_diagram(preset("fig3"), points=60)
    b = diagram.binodal
    assert np.all(np.diff(b.f_gas) > 0)  # the threshold Gamma grows with f
    assert diagram.f_c == b.f_gas[0] and 0.2 < diagram.f_c < 0.4
    # Below f_c no Gamma in (Gamma_1, Gamma_c) has coexistence: every binodal f exceeds it.
    for _, curve in diagram.variants.values():
        assert np.all(curve.f_gas >= diagram.f_c - 1e-3)


def test_elastic_and_inelastic_binodals_are_close():
    # "the results do not significantly depend on the inelasticity": at fixed f the two
    # thresholds differ by less than a tenth of the range Gamma_c - Gamma_1.
    diagram = phase_diagram(preset("fig3"), points=80)
    inelastic, elastic = diagram.binodal, diagram.variants["R = 0"][1]
    f = np.linspace(max(inelastic.f_gas[0], elastic.f_gas[0]), 0.99, 50)
    shift = np.interp(f, elastic.f_gas, elastic.gamma) - np.interp(f, inelastic.f_gas, inelastic.gamma)
    assert np.max(np.abs(shift)) < 0.1 * (diagram.critical.gamma - 0.6)
    flux = diagram.variants["with density-gradient flux"][1]
    assert np.max(np.abs(flux.f_gas - inelastic.f_gas)) < 1e-2  # the paper: "the effect of this term is small"


def test_hard_cases_at_both_ends():
    params = preset("fig3")
    low = binodal(params, 0.6 + 1e-6)
    assert low.exists[0] and 1e-17 < low.P[0] < 1e-14  # tiny pressures, relative accuracy kept
    assert low.error[0] < 1e-12 and low.area_residual[0] < 1e-12
    high = binodal(params, np.sqrt(params.delta0) - 1e-6)
    assert high.exists[0] and high.error[0] < 1e-9 and 0 < high.eps_gas[0] < 1e-11


def test_zero_d_commands_import_no_finite_element_stack(tmp_path):
    code = (
        "import sys; from bifurcation.cli import main\n"
        "for args in (['spinodal'], ['binodal'], ['phase-diagram', '--points', '5', '--out', sys.argv[1]]):\n"
        "    assert main(args + ['--json', '--quiet']) == 0\n"
        "print(sorted(m for m in ('dolfinx', 'petsc4py', 'slepc4py', 'ufl') if m in sys.modules), file=sys.stderr)\n"
    )
    run = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert run.stderr.strip().splitlines()[-1] == "[]"
    data = json.loads((tmp_path / "phase-diagram.json").read_text())
    assert {"gamma1", "critical", "f_c", "binodal", "spinodal"} <= set(data)
    assert (tmp_path / "phase-diagram.png").stat().st_size > 0 and (tmp_path / "phase-diagram.pdf").stat().st_size > 0


def test_close_packing_limit_of_the_homogeneous_pressure():
    # p_hom ~ (zeta - 1)^(delta - 1) while 1/2 < delta < 2 (frequent collisions pin T to
    # theta E_g/(1 + R/c)) and ~ (zeta - 1)^(2 delta - 3) for delta > 2 (rare collisions).
    from forms.homogeneous import close_packing_log_slope

    params = preset("fig3")
    gamma = np.array([0.65, 0.7, 1.0, 1.1, 1.3])  # away from the crossovers delta = 2 and 1/2
    delta = params.delta0 / gamma**2
    expected = np.where(delta > 2, 2 * delta - 3, delta - 1)
    assert np.allclose(close_packing_log_slope(params, gamma), expected, rtol=1e-6, atol=0)


def test_the_gas_is_a_homogeneous_state_at_the_coexistence_pressure():
    # The first equation of Eq. (8): Phi(zeta_g; P*) = 0, i.e. P* = p_hom(f_gas), checked
    # with the homogeneous solver (a different iteration from the binodal's Newton).
    for changes in MODELS.values():
        params = preset("fig3", **changes)
        result = binodal(params, GAMMAS)
        p_hom = homogeneous_state(params, gamma=GAMMAS, eps=result.eps_gas).p
        assert np.all(np.abs(p_hom / result.P - 1) < 1e-12)


def test_root_finder_refuses_non_finite_values():
    from bifurcation.errors import ConvergenceError
    from bifurcation.roots import bracketed_roots

    with pytest.raises(ConvergenceError, match="not finite"):
        bracketed_roots(lambda x, points: np.full_like(x, np.nan), [0.0], [1.0])
    roots = bracketed_roots(lambda x, points: x**3 - np.array([2.0, 10.0])[points], [0.0, 0.0], [5.0, 5.0], xtol=1e-15)
    assert np.allclose(roots, np.cbrt([2.0, 10.0]), rtol=4e-15)
