"""A wide box of parameters, by property-based testing (hypothesis, derandomized so that every
run tries the same cases): every homogeneous, spinodal and binodal call returns an answer that
meets its tolerance, checked independently, or raises the documented error (InputError for
inputs beyond double precision, ConvergenceError for a solver that stops). Never NaN where an
answer is claimed, never a silent wrong answer.

Each example records its outcome with hypothesis.event(); `pytest --hypothesis-show-statistics
tests/hard` lists how many examples got which. Most InputErrors of the box are not beyond
double precision but an overflow in forms/closures.py at large delta, which
test_hard_0d.py::test_dilute_gas_with_a_large_delta pins down (an expected failure until it is fixed).
"""
import warnings

import mpmath as mp
import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import event, given, settings, strategies as st  # noqa: E402

from bifurcation.errors import ConvergenceError, InputError  # noqa: E402
from forms.area_rule import binodal  # noqa: E402
from forms.homogeneous import homogeneous_state, spinodal  # noqa: E402
from forms.parameters import ModelParameters  # noqa: E402
from reference import PaperModel, relative_residual  # noqa: E402

BOUNDED = settings(max_examples=150, deadline=None, derandomize=True, database=None, print_blob=False)


def log_uniform(lo, hi):
    return st.floats(np.log10(lo), np.log10(hi)).map(lambda exponent: float(10.0**exponent))


# The box: every constant over decades around the paper's values, Gamma from a billionth above
# Gamma_1 to a thousand times it, f from a dilute 1e-6 to 1e-12 short of close packing.
MODELS = st.builds(
    lambda gamma1, above, **constants: ModelParameters(gamma1=gamma1, gamma=gamma1 + above * max(gamma1, 1.0), **constants),
    gamma1=st.one_of(st.just(0.0), log_uniform(1e-3, 10.0)),
    above=log_uniform(1e-9, 1e3),
    bbar=log_uniform(1e-3, 1e3),
    delta0=log_uniform(1e-2, 1e2),
    R=st.one_of(st.just(0.0), log_uniform(1e-4, 10.0)),
    alpha=st.floats(0.05, 0.99),
    c=log_uniform(1e-2, 1e2),
    a1=st.one_of(st.just(0.0), log_uniform(1e-3, 10.0)),
    sigma=log_uniform(1e-2, 1e2),
    gradient_flux=st.booleans(),
)
EPS = log_uniform(1e-12, 1e6)  # zeta - 1 = 1/f - 1


def _attempt(compute):
    """compute() with the solvers' intermediate overflow warnings off, or None after recording
    which documented error it raised (its message names where it stopped)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            return compute()
    except (InputError, ConvergenceError) as error:
        assert "gamma = " in str(error), str(error)  # says where it stopped
        event(type(error).__name__)
        return None


@BOUNDED
@given(params=MODELS, eps=EPS)
def test_homogeneous_state_meets_its_tolerance_or_says_why(params, eps):
    state = _attempt(lambda: homogeneous_state(params, eps=eps))
    if state is None:
        return
    values = [state.p, state.T_h, state.E_v, state.T_v, state.residual]
    assert all(np.isfinite(v[()]) for v in values) and state.p[()] > 0
    assert state.residual[()] <= 1e-10
    with mp.workdps(60):  # the paper's equations, term by term, at the returned state
        model, zeta = PaperModel(params), 1 + mp.mpf(eps)
        T, E = mp.mpf(float(state.T_h)), mp.mpf(float(state.E_v))
        independent = max(relative_residual(model.eq4_terms(zeta, T, E)), relative_residual(model.eq5_terms(zeta, T, E)))
    assert float(independent) < 1e-9
    event("state within tolerance")


def _answered(compute, absent: str):
    """compute()'s outcome (a tuple led by a Spinodal or Binodal), or None when there is no answer
    to check: a documented error, or the documented absence (every float field NaN where
    exists is False), each recorded as an event."""
    outcome = _attempt(compute)
    if outcome is None:
        return None
    result = outcome[0]
    if result.exists[0]:
        return outcome
    fields = {key: value[0] for key, value in vars(result).items()
              if key != "gamma" and isinstance(value, np.ndarray) and value.dtype.kind == "f"}
    assert all(np.isnan(value) for value in fields.values()), fields
    event(absent)
    return None


def _spinodal_and_neighbours(params):
    result = spinodal(params)
    around = homogeneous_state(params, eps=result.eps[0] * np.array([0.98, 1.0, 1.02])).p if result.exists[0] else None
    return result, around


@BOUNDED
@given(params=MODELS)
def test_spinodal_is_a_pressure_maximum_or_absent(params):
    outcome = _answered(lambda: _spinodal_and_neighbours(params), "no spinodal")
    if outcome is None:
        return
    result, around = outcome
    # f rounds to 1 where the spinodal is within 1e-16 of close packing (at Gamma_c): eps keeps it.
    assert 0 < result.f[0] <= 1 and result.eps[0] > 0 and np.isfinite(result.p[0])
    assert around[1] == pytest.approx(result.p[0], rel=1e-12)
    # A maximum of p_hom (to round-off: at Gamma_c the maximum is flat up to close packing).
    assert around[1] >= max(around[0], around[2]) * (1 - 1e-12)
    event("spinodal: a maximum of p")


def _binodal_gas_and_spinodal(params):
    result = binodal(params)
    if not result.exists[0]:
        return result, None, None
    return result, homogeneous_state(params, eps=result.eps_gas[0]), spinodal(params)


@BOUNDED
@given(params=MODELS)
def test_binodal_gas_is_a_homogeneous_state_at_the_coexistence_pressure(params):
    outcome = _answered(lambda: _binodal_gas_and_spinodal(params), "no coexistence")
    if outcome is None:
        return
    result, gas, spin = outcome
    assert np.all(np.isfinite([result.P[0], result.f_gas[0], result.eps_gas[0], result.error[0]]))
    assert gas.p[()] == pytest.approx(result.P[0], rel=1e-8)  # Phi(zeta_g; P*) = 0
    assert result.area_residual[0] < 1e-7  # the area rule, Eq. (8)
    assert result.eps_gas[0] > spin.eps[0]  # the gas lies on the dilute side of the spinodal (in eps: f may round to 1)
    event("coexistence within tolerance")
