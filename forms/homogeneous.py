"""Homogeneous steady states of Eqs. (4)-(5): uniform density, no mesh, no dolfinx.

At uniform density the conduction term vanishes and the state is fixed by Phi(1/f; P) = 0,
one equation for the pressure P at each (f, Gamma). It is solved vectorised over arrays of
f and Gamma by a bracketed Newton iteration in ln P:

* an upper bracket is exact: at T = theta E_g (theta = T_v/E_v) Eq. (4) gives E_v = E_g,
  T_v = T and the heat balance is a pure loss, while as P -> 0 it is a pure gain;
* derivatives are complex-step derivatives of the very closures that define Phi, so they
  are exact to round-off and nothing is typed twice;
* the iteration stops when the Newton step in ln P, or the bracket, falls below 8 ulps,
  and keeps the better end of the bracket: against a 250-digit solution of the paper's
  equations P is good to 4e-14 relative over the whole valid range.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from bifurcation.errors import ConvergenceError
from forms import closures as cl
from forms.parameters import ModelParameters, ParameterError, check_filling_fraction

__all__ = [
    "HomogeneousState",
    "homogeneous_state",
    "pressure_slope",
    "negative_compressibility",
    "balance_residuals",
]

_COMPLEX_STEP = 1e-20
_MAX_ITERATIONS = 200


@dataclass(frozen=True)
class HomogeneousState:
    """Uniform steady state(s); every field is an array of the broadcast shape of (f, gamma).

    p is the horizontal pressure, T_h and T_v the horizontal and vertical temperatures,
    E_v the vertical kinetic energy (all in units of g^2/omega^2 per particle, p per d^2).
    residual_vertical and residual_horizontal are the residuals of Eqs. (4) and (5), each
    relative to the largest of its terms.
    """

    f: np.ndarray
    gamma: np.ndarray
    p: np.ndarray
    T_h: np.ndarray
    E_v: np.ndarray
    T_v: np.ndarray
    residual_vertical: np.ndarray
    residual_horizontal: np.ndarray

    @property
    def residual(self) -> np.ndarray:
        return np.maximum(self.residual_vertical, self.residual_horizontal)


def _check_gamma(params: ModelParameters, gamma) -> np.ndarray:
    gamma = np.asarray(params.gamma if gamma is None else gamma, dtype=float)
    bad = ~(np.isfinite(gamma) & (gamma > params.gamma1))
    if bad.any():
        raise ParameterError("gamma", float(gamma[bad].flat[0]), f"gamma > gamma1 = {params.gamma1:g}")
    return gamma


def _inputs(params, f, gamma):
    check_filling_fraction(f)
    f, gamma = np.broadcast_arrays(np.asarray(f, dtype=float), _check_gamma(params, gamma))
    eps = (1.0 - f) / f  # 1 - f is exact for f >= 1/2, where eps is small
    return f, gamma, eps, cl.Coefficients.from_parameters(params, gamma)


def _imbalance(eps, P, k):
    """(loss - gain) / (loss + gain) of the horizontal temperature: in (-1, 1), zero at a homogeneous state."""
    gain, loss = cl.heat_rates(eps, P, k)
    return (loss - gain) / (loss + gain)


def _solve_pressure(eps, k, f, gamma):
    """P at each point of the flat arrays eps, f, gamma (k's arrays of the same length)."""
    # T = theta E_g is the exact upper bracket (see the module docstring); x = ln(P / P_upper).
    upper = cl.vertical_fraction(eps, k.delta) * k.sqrt_Eg**2 / cl.temperature(eps, 1.0)

    def value_and_slope(x, points):
        here = dataclasses.replace(k, delta=k.delta[points], sqrt_Eg=k.sqrt_Eg[points])
        r = _imbalance(eps[points], upper[points] * np.exp(x) * (1 + 1j * _COMPLEX_STEP), here)
        return r.real, r.imag / _COMPLEX_STEP

    hi = np.zeros(eps.shape)
    lo = np.full(eps.shape, -1.0)
    pending = np.arange(eps.size)  # points whose lower bracket is not yet below the root
    while pending.size:
        r_lo, _ = value_and_slope(lo[pending], pending)
        pending = pending[r_lo >= 0]
        hi[pending] = lo[pending]
        lo[pending] *= 2
        if pending.size and lo[pending[0]] < -4096:
            _fail(pending, f, gamma, "no lower bracket for the pressure")

    x = hi.copy()
    r_lo, r_hi = np.full(eps.shape, -1.0), np.ones(eps.shape)  # imbalance at the bracket ends
    active = np.arange(eps.size)  # Newton steps only where not yet converged
    for _ in range(_MAX_ITERATIONS):
        xa = x[active]
        r, slope = value_and_slope(xa, active)
        below, above = r < 0, r > 0
        lo_a, r_lo_a = np.where(below, xa, lo[active]), np.where(below, r, r_lo[active])
        hi_a, r_hi_a = np.where(above, xa, hi[active]), np.where(above, r, r_hi[active])
        with np.errstate(divide="ignore", invalid="ignore"):
            newton = xa - r / slope
        inside = np.isfinite(newton) & (newton >= lo_a) & (newton <= hi_a)
        ulps = 8 * np.spacing(np.maximum(1.0, np.abs(xa)))
        converged = (r == 0) | (inside & (np.abs(newton - xa) <= ulps)) | (hi_a - lo_a <= ulps)
        # A converged point keeps the better end of its bracket, not the last bisection point.
        best = np.where(r == 0, xa, np.where(np.abs(r_lo_a) < np.abs(r_hi_a), lo_a, hi_a))
        x[active] = np.where(converged, best, np.where(inside, newton, 0.5 * (lo_a + hi_a)))
        lo[active], hi[active], r_lo[active], r_hi[active] = lo_a, hi_a, r_lo_a, r_hi_a
        active = active[~converged]
        if not active.size:
            return upper * np.exp(x)
    _fail(active, f, gamma, f"pressure not converged in {_MAX_ITERATIONS} iterations")


def _fail(points, f, gamma, what):
    first = points[0]
    raise ConvergenceError(f"homogeneous state: {what} at f = {f[first]!r}, gamma = {gamma[first]!r}")


def balance_residuals(eps, T, E_v, k):
    """Relative residuals of Eqs. (4) and (5) at uniform density, evaluated term by term as printed."""
    lam = cl.mean_free_path(eps)
    collision = k.c * np.sqrt(T) / lam
    s = np.sqrt(E_v)
    T_v = cl.vertical_fraction(eps, k.delta) * E_v
    vertical = np.stack(np.broadcast_arrays(k.bbar * k.sqrt_Eg, -k.bbar * s, -collision * T_v, collision * T))
    horizontal = np.stack(np.broadcast_arrays(-k.bbar * T / s, -k.R * T**1.5 / lam, collision * T_v, -collision * T))

    def relative(terms):
        return np.abs(terms.sum(axis=0)) / np.abs(terms).max(axis=0)

    return relative(vertical), relative(horizontal)


def homogeneous_state(params: ModelParameters, f, gamma=None) -> HomogeneousState:
    """Homogeneous steady state at filling fraction(s) f and plate acceleration(s) gamma.

    f and gamma broadcast against each other; gamma defaults to params.gamma. Raises
    ParameterError for f outside (0, 1) or gamma <= gamma1, ConvergenceError if the
    pressure iteration fails (it names the (f, gamma) where it stopped).
    """
    f, gamma, eps, k = _inputs(params, f, gamma)
    flat = dataclasses.replace(k, delta=np.ravel(k.delta), sqrt_Eg=np.ravel(k.sqrt_Eg))
    P = _solve_pressure(eps.ravel(), flat, f.ravel(), gamma.ravel()).reshape(eps.shape)
    T = cl.temperature(eps, P)
    E_v = cl.sqrt_vertical_energy(eps, P, k) ** 2
    T_v = cl.vertical_fraction(eps, k.delta) * E_v
    res_vertical, res_horizontal = balance_residuals(eps, T, E_v, k)
    return HomogeneousState(f, gamma, P, T, E_v, T_v, res_vertical, res_horizontal)


def pressure_slope(params: ModelParameters, f, gamma=None, state: HomogeneousState | None = None) -> np.ndarray:
    """dp/df along the homogeneous branch at fixed gamma (negative: negative compressibility).

    Implicit differentiation of Phi(1/f; P) = 0 with complex-step partial derivatives.
    """
    f, gamma, eps, k = _inputs(params, f, gamma)
    P = (state if state is not None else homogeneous_state(params, f, gamma)).p
    h = _COMPLEX_STEP
    d_lnP = _imbalance(eps, P * (1 + 1j * h), k).imag / h
    d_eps = _imbalance(eps * (1 + 1j * h), P, k).imag / (h * eps)
    return P * (-d_eps / d_lnP) * (-1.0 / f**2)


def negative_compressibility(params: ModelParameters, gamma=None, samples: int = 400) -> list[tuple[float, float]]:
    """Intervals (f_start, f_stop) of f where dp/df < 0 at one gamma, ends located to 1e-13.

    f is sampled uniformly in ln(zeta - 1) from zeta - 1 = 1e-6 to 1e4, which resolves both
    the dilute side and the approach to close packing.
    """
    from scipy.optimize import brentq

    gamma = float(_check_gamma(params, gamma))
    f = 1.0 / (1.0 + np.logspace(4, -6, samples))
    slope = pressure_slope(params, f, gamma)

    def slope_at(x):
        return float(pressure_slope(params, x, gamma))

    sign_changes = np.flatnonzero(np.sign(slope[:-1]) != np.sign(slope[1:]))
    ends = [brentq(slope_at, f[i], f[i + 1], xtol=1e-15, rtol=1e-13) for i in sign_changes]
    if slope[0] < 0:
        ends.insert(0, float(f[0]))
    if slope[-1] < 0:
        ends.append(float(f[-1]))
    return list(zip(ends[::2], ends[1::2]))
