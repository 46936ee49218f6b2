"""Homogeneous states against a 250-digit solution of the paper's Eqs. (4)-(5) and their limits."""
import mpmath as mp
import numpy as np
import pytest

from forms import closures as cl
from forms.homogeneous import homogeneous_state, negative_compressibility, pressure_slope
from forms.parameters import ParameterError, preset
from reference import PaperModel, relative_residual

F_GRID = np.concatenate([np.geomspace(1e-4, 0.5, 12), 1 - np.geomspace(0.4, 1e-6, 12)])
GAMMA_GRID = np.concatenate([0.6 + np.geomspace(1e-6, 0.3, 8), np.linspace(1.0, 10.0, 6)])
CASES = [("fig1", {}), ("fig2", {}), ("fig3", {"R": 0.0})]


@pytest.mark.parametrize("name, overrides", CASES)
def test_residuals_of_eqs_4_and_5_across_the_valid_range(name, overrides):
    params = preset(name, **overrides)
    state = homogeneous_state(params, F_GRID[:, None], GAMMA_GRID[None, :])
    assert state.p.shape == (F_GRID.size, GAMMA_GRID.size)
    assert np.all(state.residual < 1e-12)
    worst = 0.0
    with mp.workdps(40):  # the residuals, recomputed term by term from the paper's form
        for index in np.ndindex(state.p.shape):
            model = PaperModel(params, state.gamma[index])
            zeta = 1 / mp.mpf(state.f[index])
            T, E = mp.mpf(state.T_h[index]), mp.mpf(state.E_v[index])
            worst = max(worst, relative_residual(model.eq4_terms(zeta, T, E)), relative_residual(model.eq5_terms(zeta, T, E)))
    assert worst < 1e-12


@pytest.mark.parametrize("name, overrides", CASES)
def test_pressure_matches_a_high_precision_solution(name, overrides):
    params = preset(name, **overrides)
    corners_f, corners_gamma = np.meshgrid([1e-4, 0.3, 0.5, 0.81, 0.999, 1 - 1e-6], [0.6 + 1e-6, 0.61, 0.9, 3.0, 10.0])
    rng = np.random.default_rng(7)  # and points spread in ln(zeta - 1) and ln(Gamma - Gamma_1)
    f = np.concatenate([corners_f.ravel(), 1 / (1 + 10 ** rng.uniform(-6, 4, 40))])
    gamma = np.concatenate([corners_gamma.ravel(), 0.6 + 10 ** rng.uniform(-6, np.log10(9.4), 40)])
    state = homogeneous_state(params, f, gamma)
    with mp.workdps(250):  # textbook root and naive Phi each cancel ~60 digits at the coldest corner
        for index in np.ndindex(state.p.shape):
            model = PaperModel(params, state.gamma[index])
            exact = model.homogeneous_pressure(state.f[index], state.p[index])
            # 1e-12 is the requirement; 1e-13 keeps a margin that still catches a sloppy stop
            assert abs(state.p[index] - exact) <= 1e-13 * exact, (index, state.p[index], exact)
            zeta = 1 / mp.mpf(state.f[index])
            s = model.sqrt_energy(zeta, exact)
            assert abs(state.E_v[index] - s**2) <= 1e-12 * s**2
            assert abs(state.T_h[index] - model.temperature(zeta, exact)) <= 1e-12 * model.temperature(zeta, exact)


@pytest.mark.parametrize("f, gamma", [(0.999969856, 0.600007761), (0.998531987, 0.600001438), (0.999621683, 0.600161473)])
def test_dense_cold_states_are_solved_to_round_off(f, gamma):
    # Dense and barely detached: Newton and the bracket meet within a few ulps of ln P, and a
    # stop on the bracket's bisection side once left errors of 1e-13 here (now ~5e-15).
    params = preset("fig1")
    P = float(homogeneous_state(params, f, gamma).p)
    with mp.workdps(250):
        exact = PaperModel(params, gamma).homogeneous_pressure(f, P)
    assert abs(P - exact) <= 3e-14 * exact


@pytest.mark.parametrize("name, overrides", CASES)
def test_eq6_temperature_ratio(name, overrides):
    params = preset(name, **overrides)
    state = homogeneous_state(params, F_GRID[:, None], GAMMA_GRID[None, :])
    n = cl.N_C * state.f
    lam = 1 / (np.sqrt(8) * n) * (cl.N_C - n) / (cl.N_C - cl.A2 * n)  # Eq. (3) as printed
    # where n_c - n has lost digits to round-off, the eps form of the same lambda
    lam = np.where(state.f > 0.99, cl.mean_free_path((1 - state.f) / state.f), lam)
    eq6 = 1 + params.bbar * lam / (params.c * np.sqrt(state.T_h * state.E_v)) + params.R / params.c
    assert np.allclose(state.T_v / state.T_h, eq6, rtol=1e-12, atol=0)


@pytest.mark.parametrize("R, rate", [(0.0885, 2 / 3), (0.0, 2.0)])
def test_large_gamma_limit_of_the_temperature_ratio(R, rate):
    # T_v/T_h -> 1 + R/c. By dominant balance in Eq. (5) the gap closes like Gamma^(-2/3)
    # when R > 0 (bbar sqrt(E_g) ~ R T^(3/2)/lambda) and like Gamma^(-2) when R = 0.
    params = preset("fig1", R=R)
    gamma = 100.0 * 2.0 ** np.arange(6)
    state = homogeneous_state(params, 0.5, gamma)
    gap = state.T_v / state.T_h - (1 + R / params.c)
    assert np.all(gap > 0)
    observed = np.log2(gap[:-1] / gap[1:])
    assert abs(observed[-1] - rate) < 0.03
    assert np.all(np.diff(np.abs(observed - rate)) < 0)  # the rate converges too


def test_there_is_exactly_one_homogeneous_state():
    # Phi(1/f; P) changes sign once along P in (1e-60, 1e6), at the solver's root.
    params = preset("fig2")
    f = np.array([1e-4, 0.2, 0.5, 0.81, 0.95, 1 - 1e-6])[:, None, None]
    gamma = np.array([0.6 + 1e-6, 0.7, 0.9, 2.0, 10.0])[None, :, None]
    P = np.geomspace(1e-60, 1e6, 6000)[None, None, :]
    k = cl.Coefficients.from_parameters(params, gamma)
    eps = (1 - f) / f
    sign = np.sign(cl.source(eps, P, k))
    changes = np.count_nonzero(sign[..., 1:] != sign[..., :-1], axis=-1)
    assert np.all(changes == 1)
    root = homogeneous_state(params, f[..., 0], gamma[..., 0]).p
    last_negative = np.take_along_axis(P, np.argmax(sign > 0, axis=-1)[..., None] - 1, axis=-1)[..., 0]
    assert np.all((root > last_negative) & (root < last_negative * P[0, 0, 1] / P[0, 0, 0]))


def test_broadcasting_and_scalars():
    params = preset("fig3")
    state = homogeneous_state(params, 0.5)
    assert state.p.shape == ()
    grid = homogeneous_state(params, np.array([0.2, 0.5, 0.7])[:, None], np.array([0.8, 0.9, 1.5, 4.0]))
    assert grid.T_h.shape == (3, 4)
    assert grid.p[1, 1] == pytest.approx(float(state.p), rel=1e-15)


@pytest.mark.parametrize("f", [0.0, 1.0, 1.2, -0.1, np.nan])
def test_filling_fraction_out_of_range(f):
    with pytest.raises(ParameterError, match=r"1e-100 <= f < 1") as raised:
        homogeneous_state(preset("fig3"), [0.5, f])
    assert raised.value.name == "f"


def test_gamma_at_threshold():
    with pytest.raises(ParameterError, match=r"gamma1 = 0.6 < gamma <= 1e\+50") as raised:
        homogeneous_state(preset("fig3"), 0.5, [0.9, 0.6])
    assert raised.value.name == "gamma"


def test_pressure_slope_converges_to_finite_differences():
    params = preset("fig2")
    f = np.array([0.05, 0.3, 0.6, 0.9, 0.999])
    slope = pressure_slope(params, f)
    errors = []
    for relative_step in (1e-2, 1e-3):
        h = relative_step * np.minimum(f, 1 - f)
        central = (homogeneous_state(params, f + h).p - homogeneous_state(params, f - h).p) / (2 * h)
        errors.append(np.abs(central - slope) / np.abs(slope))
    order = np.log10(errors[0] / errors[1])  # per decade of h: 2 for a central difference
    assert np.all(order > 1.9)


def test_negative_compressibility_starts_at_the_pressure_maximum():
    params = preset("fig2")
    intervals = negative_compressibility(params, 0.9)
    assert len(intervals) == 1
    f_start, f_stop = intervals[0]
    assert f_stop == pytest.approx(1 - 1e-6)  # p falls all the way to close packing
    peak = homogeneous_state(params, f_start).p
    for offset in (1e-2, 1e-4):
        assert np.all(homogeneous_state(params, [f_start - offset, f_start + offset]).p < peak)


def test_homogeneous_states_need_no_finite_element_stack():
    # 0D work must not pay for (or depend on) dolfinx, UFL or PETSc.
    import subprocess
    import sys

    code = ("import sys; from forms.homogeneous import homogeneous_state; from forms.parameters import preset; "
            "homogeneous_state(preset('fig3'), 0.5); "
            "print(sorted(m for m in ('dolfinx', 'ufl', 'petsc4py', 'mpi4py') if m in sys.modules))")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "[]"


def test_a_solver_that_runs_out_of_iterations_says_where(monkeypatch):
    import forms.homogeneous as homogeneous
    from bifurcation.errors import ConvergenceError

    monkeypatch.setattr(homogeneous, "_MAX_ITERATIONS", 2)
    with pytest.raises(ConvergenceError, match=r"at f = 0.3, gamma = 0.9"):
        homogeneous.homogeneous_state(preset("fig3"), [0.3, 0.6], 0.9)


@pytest.mark.parametrize("eps", [1e-20, 1e-60, 1e-150])
def test_elastic_dense_states_beyond_the_resolution_of_P(eps):
    # R = 0 next to close packing: T = theta E_g (1 - 1e-60 or so); the solver's variable
    # ln(P/P_sat) resolves what P alone cannot. Checked against the paper's equations at
    # enough digits to see that relative 1e-60.
    params = preset("fig3", R=0.0, gamma=1.1)
    P = float(homogeneous_state(params, eps=eps).p)
    with mp.workdps(int(2 * -np.log10(eps)) + 60):
        model = PaperModel(params)
        zeta = 1 + mp.mpf(eps)
        exact = model.homogeneous_pressure(1 / zeta, P)
    assert abs(P - exact) <= 1e-13 * exact
    assert pressure_slope(params, eps=eps) < 0  # delta > 1: p falls towards close packing
