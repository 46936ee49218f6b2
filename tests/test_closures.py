"""Closures against hand-derived limits and a 400-digit transcription of the paper."""
import mpmath as mp
import numpy as np
import pytest

from forms import closures as cl
from forms.parameters import preset
from reference import PaperModel, relative_residual

TINY = [1e-30, 1e-300]


def test_mean_free_path_near_close_packing():
    # lambda -> (1 - n/n_c)/2 as zeta -> 1; by hand the ratio is 1 + (2 - 1/(1 - a2)) eps + O(eps^2).
    eps = np.array([1e-2, 1e-4, 1e-8, 1e-16, 1e-30, 1e-300])
    one_minus_n_over_nc = eps / (1 + eps)  # 1 - 1/zeta, without the round-off of 1 - n/n_c
    ratio = cl.mean_free_path(eps) / (one_minus_n_over_nc / 2)
    slope = 2 - 1 / (1 - cl.A2)
    assert np.all(np.abs(ratio - 1 - slope * eps) <= 2 * eps**2 + 4e-16)


def test_bouncing_energy_vanishes_at_the_threshold():
    assert cl.bouncing_energy(0.6, 0.6, 0.9) == 0.0
    # linear in Gamma - Gamma_1, slope c1 Gamma_1 / (1 - alpha + c2 (1 - alpha)^2) = 3.8 * 0.6 / 0.1445
    assert cl.bouncing_energy(0.6 + 1e-6, 0.6, 0.9) / 1e-6 == pytest.approx(3.8 * 0.6 / 0.1445, rel=3e-6)


@pytest.mark.parametrize("name", ["fig1", "fig2"])
def test_quadratic_root_satisfies_eq4(name):
    # s from the cancellation-free formula, checked in the paper's form of Eq. (4) at 50 digits.
    rng = np.random.default_rng(4)
    eps = 10 ** rng.uniform(-12, 3, 300)
    P = 10 ** rng.uniform(-9, 3, 300)
    gamma = 0.6 + 10 ** rng.uniform(-6, 1, 300)
    params = preset(name)
    s = cl.sqrt_vertical_energy(eps, P, cl.Coefficients.from_parameters(params, gamma))
    worst = 0.0
    with mp.workdps(50):
        for e, p, g, root in zip(eps, P, gamma, s):
            model = PaperModel(params, g)
            zeta = 1 + mp.mpf(e)
            T = model.temperature(zeta, mp.mpf(p))
            worst = max(worst, relative_residual(model.eq4_terms(zeta, T, mp.mpf(root) ** 2)))
    assert worst < 1e-14


CLOSURES = {
    "mean_free_path": (lambda e, P, k: cl.mean_free_path(e), lambda m, z, P: m.mean_free_path(z)),
    "temperature": (lambda e, P, k: cl.temperature(e, P), lambda m, z, P: m.temperature(z, P)),
    "pressure": (lambda e, P, k: cl.pressure(e, cl.temperature(e, P)), lambda m, z, P: P),
    "conductivity": (cl.conductivity, lambda m, z, P: m.conductivity(z, P)),
    "sqrt_vertical_energy": (cl.sqrt_vertical_energy, lambda m, z, P: m.sqrt_energy(z, P)),
    "source": (cl.source, lambda m, z, P: m.source(z, P)),
    "flux_coefficient": (cl.flux_coefficient, lambda m, z, P: m.flux_coefficient(z, P)),
}


@pytest.mark.parametrize("eps", TINY + [1e-6, 0.5, 30.0])
@pytest.mark.parametrize("gradient_flux", [False, True])
@pytest.mark.parametrize("gamma", [0.6 + 1e-6, 0.9, 2.0])
def test_closures_are_exact_down_to_close_packing(eps, gradient_flux, gamma):
    params = preset("fig3", gamma=gamma, gradient_flux=gradient_flux)
    k = cl.Coefficients.from_parameters(params)
    # 1 + eps needs -log10(eps) digits to differ from 1, and the textbook root of Eq. (4)
    # loses -log10(4 a q / bbar^2) ~ (delta - 1/2) (-log10 eps) more to cancellation.
    digits = 60 + int(4 * max(0.0, -np.log10(eps)))
    with mp.workdps(digits):
        model = PaperModel(params)
        zeta = 1 + mp.mpf(eps)
        for P in (1e-7, 2.5):
            for name, (ours, paper) in CLOSURES.items():
                value = ours(eps, P, k)
                exact = paper(model, zeta, mp.mpf(P))
                assert np.isfinite(value), name
                assert abs(value - exact) <= 1e-13 * abs(exact), (name, P, value, float(exact))


def test_source_sign_near_close_packing_is_the_papers_asymptotics():
    # With delta > 1, Phi ~ (R + c) T^(3/2)/lambda ~ eps^(1/2) and F ~ eps^(-1/2) as eps -> 0 (docs/theory.md).
    params = preset("fig3", gamma=0.9)
    k = cl.Coefficients.from_parameters(params)
    eps = np.array([1e-20, 1e-40, 1e-60])
    phi, F = cl.source(eps, 1.0, k), cl.flux_coefficient(eps, 1.0, k)
    assert np.all(phi > 0)
    assert np.allclose(phi[1:] / phi[:-1], 1e-10, rtol=1e-6)
    assert np.allclose(F[1:] / F[:-1], 1e10, rtol=1e-6)


def test_closures_accept_complex_arguments_for_complex_step_derivatives():
    k = cl.Coefficients.from_parameters(preset("fig3"))
    eps, P, h = 0.3, 1.7, 1e-20
    derivative = cl.source(eps, P * (1 + 1j * h), k).imag / (h * P)
    central = (cl.source(eps, P * (1 + 1e-6), k) - cl.source(eps, P * (1 - 1e-6), k)) / (2e-6 * P)
    assert derivative == pytest.approx(central, rel=1e-8)
