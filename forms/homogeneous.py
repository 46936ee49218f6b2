"""Homogeneous steady states of Eqs. (4)-(5): uniform density, no mesh, no dolfinx.

At uniform density the conduction term vanishes and the state is fixed by Phi(1/f; P) = 0,
one equation for the pressure P at each (f, Gamma). It is solved vectorised over arrays of
f and Gamma by a bracketed Newton iteration in ln(-x), x = ln(P/P_sat) = ln(T/(theta E_g)):

* x = 0 is an exact upper bound: at T = theta E_g (theta = T_v/E_v) Eq. (4) gives E_v = E_g,
  T_v = T and the heat balance is a pure loss, while as x -> -inf it is a pure gain;
* x is also the variable that resolves the state: near close packing with R = 0 the
  homogeneous T is within a relative 1e-60 of theta E_g, beyond any double P, but not
  beyond x (see closures.heat_rates_at_ratio); ln(-x) makes bisection geometric in x;
* derivatives are complex-step derivatives of the very closures that define Phi, so they
  are exact to round-off and nothing is typed twice;
* the iteration stops when the Newton step, or the bracket, falls below 8 ulps of ln(-x) or
  the steps stall at the round-off floor, and keeps the better end of the bracket: against a
  250-digit solution of the paper's equations P is good to 4e-14 relative over the whole
  valid range.
"""
from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass

import numpy as np

from bifurcation.errors import ConvergenceError, InputError
from bifurcation.roots import bracketed_roots
from forms import closures as cl
from forms.parameters import LARGEST_GAMMA, ModelParameters, ParameterError, check_filling_fraction

__all__ = [
    "bracketed_in_gamma",
    "HomogeneousState",
    "homogeneous_state",
    "homogeneous_pressure",
    "pressure_slope",
    "negative_compressibility",
    "spinodal",
    "Spinodal",
    "close_packing_log_slope",
    "balance_residuals",
]

_MAX_ITERATIONS = 200
_RESIDUAL_LIMIT = 1e-10  # a returned state is good to this, or an error; 1e-13 is typical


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
    bad = ~(np.isfinite(gamma) & (gamma > params.gamma1) & (gamma <= LARGEST_GAMMA))
    if bad.any():
        raise ParameterError("gamma", float(gamma[bad].flat[0]), f"gamma1 = {params.gamma1!r} < gamma <= {LARGEST_GAMMA:g}")
    return gamma


def _inputs(params, f, gamma, eps=None):
    """Broadcast (f, gamma, eps = 1/f - 1, coefficients); eps may be given instead of f, to
    reach states closer to close packing than f = 1 - 1e-16."""
    gamma = _check_gamma(params, gamma)
    if eps is None:
        check_filling_fraction(f)
        f, gamma = np.broadcast_arrays(np.asarray(f, dtype=float), gamma)
        eps = (1.0 - f) / f  # 1 - f is exact for f >= 1/2, where eps is small
    else:
        eps = np.asarray(eps, dtype=float)
        if not np.all(np.isfinite(eps) & (eps > 0)):
            raise ParameterError("eps", float(eps[~(np.isfinite(eps) & (eps > 0))].flat[0]), "eps = 1/f - 1 > 0")
        eps, gamma = np.broadcast_arrays(eps, gamma)
        f = 1.0 / (1.0 + eps)
    return f, gamma, eps, cl.Coefficients.from_parameters(params, gamma)


def _imbalance_at_ratio(eps, log_ratio, k):
    gain, loss, _ = cl.heat_rates_at_ratio(eps, log_ratio, k)
    return (loss - gain) / (loss + gain)


# ln(-x) at which the search starts: x = -1e-304, next to the exact bound x = 0.
_LN_SMALLEST_RATIO = -700.0


def _solve_log_ratio(eps, k, f, gamma, guess=None):
    """x = ln(T/(theta E_g)) = ln(P/P_sat) < 0 of the homogeneous state at each point of the
    flat arrays eps, f, gamma (k's arrays of the same length); Newton starts from guess (x
    values, e.g. of a nearby state) where given.

    The unknown is y = ln(-x): x ranges from -1e-60 (R = 0 near close packing) to -100, and
    bisection and Newton steps in y are geometric in x. q(y) = -imbalance increases with y.
    """

    def value_and_slope(y, points):
        q = -_imbalance_at_ratio(eps[points], -np.exp(y + 1j * cl.COMPLEX_STEP), k.at(points))
        return q.real, q.imag / cl.COMPLEX_STEP

    lo = np.full(eps.shape, _LN_SMALLEST_RATIO)
    hi = np.zeros(eps.shape)  # x = -1, moved down until the heat balance is a net gain
    pending = np.arange(eps.size)
    while pending.size:
        q_hi, _ = value_and_slope(hi[pending], pending)
        if not np.all(np.isfinite(q_hi)):
            _fail(pending[~np.isfinite(q_hi)], f, gamma, "the heat balance is not finite", InputError)
        pending = pending[~(q_hi > 0)]
        lo[pending] = hi[pending]
        hi[pending] += np.log(2.0)
        underflow = ~(cl.saturation_pressure(eps[pending], k.at(pending)) * np.exp(-np.exp(hi[pending])) > 0)
        if underflow.any():
            _fail(pending[underflow], f, gamma, "the pressure is below the smallest floating-point number", InputError)

    y = hi.copy() if guess is None else np.clip(np.log(-guess), lo, hi)
    q_lo, q_hi = np.full(eps.shape, -1.0), np.ones(eps.shape)  # values at the bracket ends
    last_step = np.full(eps.shape, np.inf)
    active = np.arange(eps.size)  # Newton steps only where not yet converged
    for _ in range(_MAX_ITERATIONS):
        ya = y[active]
        q, slope = value_and_slope(ya, active)
        below, above = q < 0, q > 0
        lo_a, q_lo_a = np.where(below, ya, lo[active]), np.where(below, q, q_lo[active])
        hi_a, q_hi_a = np.where(above, ya, hi[active]), np.where(above, q, q_hi[active])
        with np.errstate(divide="ignore", invalid="ignore"):
            newton = ya - q / slope
        inside = np.isfinite(newton) & (newton >= lo_a) & (newton <= hi_a)
        ulps = 8 * np.spacing(np.maximum(1.0, np.abs(ya)))
        step = np.abs(newton - ya)
        # Newton steps that no longer shrink have reached the round-off floor of the imbalance.
        stalled = inside & (step <= 1e-12) & (step >= 0.5 * last_step[active])
        last_step[active] = np.where(inside, step, np.inf)
        converged = (q == 0) | (inside & (step <= ulps)) | stalled | (hi_a - lo_a <= ulps)
        # A converged point keeps the better end of its bracket, not the last bisection point.
        best = np.where(q == 0, ya, np.where(np.abs(q_lo_a) < np.abs(q_hi_a), lo_a, hi_a))
        y[active] = np.where(converged, best, np.where(inside, newton, 0.5 * (lo_a + hi_a)))
        lo[active], hi[active], q_lo[active], q_hi[active] = lo_a, hi_a, q_lo_a, q_hi_a
        active = active[~converged]
        if not active.size:
            return -np.exp(y)
    _fail(active, f, gamma, f"pressure not converged in {_MAX_ITERATIONS} iterations")


def _fail(points, f, gamma, what, error=ConvergenceError):
    """Raise error at the first of points. InputError: the inputs, each within its range, together
    give a state beyond double precision (no solver could do better); ConvergenceError: the solver failed."""
    first = points[0]
    where = f"at f = {float(f[first])!r}, gamma = {float(gamma[first])!r}"
    if error is InputError:
        raise InputError(f"homogeneous state {where}: {what}; these inputs together are beyond double precision "
                         "(allowed: states that fit in it)")
    raise ConvergenceError(f"homogeneous state: {what} {where}")


def balance_residuals(eps, T, E_v, k):
    """Relative residuals of Eqs. (4) and (5) at uniform density, evaluated term by term as printed."""
    lam = cl.mean_free_path(eps)
    collision = k.c * np.sqrt(T) / lam
    s = np.sqrt(E_v)
    T_v = cl.vertical_fraction(eps, k.delta) * E_v
    vertical = np.stack(np.broadcast_arrays(k.bbar * k.sqrt_Eg, -k.bbar * s, -collision * T_v, collision * T))
    horizontal = np.stack(np.broadcast_arrays(-k.bbar * T / s, -k.R / k.c * collision * T, collision * T_v, -collision * T))

    def relative(terms):
        return np.abs(terms.sum(axis=0)) / np.abs(terms).max(axis=0)

    return relative(vertical), relative(horizontal)


def _log_ratio(f, gamma, eps, k):
    flat = dataclasses.replace(k, delta=np.ravel(k.delta), sqrt_Eg=np.ravel(k.sqrt_Eg))
    return _solve_log_ratio(eps.ravel(), flat, f.ravel(), gamma.ravel()).reshape(eps.shape)


def homogeneous_state(params: ModelParameters, f=None, gamma=None, *, eps=None) -> HomogeneousState:
    """Homogeneous steady state at filling fraction(s) f and plate acceleration(s) gamma.

    f and gamma broadcast against each other; gamma defaults to params.gamma. Instead of f,
    eps = 1/f - 1 = zeta - 1 may be given, for states within 1e-16 of close packing. Raises
    ParameterError for f outside [1e-100, 1) or gamma outside (gamma1, 1e50], InputError for
    inputs that are each in range but together give a state beyond double precision,
    ConvergenceError if the pressure iteration fails (each names the (f, gamma) where it stopped).
    """
    f, gamma, eps, k = _inputs(params, f, gamma, eps)
    P = cl.saturation_pressure(eps, k) * np.exp(_log_ratio(f, gamma, eps, k))
    T = cl.temperature(eps, P)
    E_v = cl.sqrt_vertical_energy(eps, P, k) ** 2
    T_v = cl.vertical_fraction(eps, k.delta) * E_v
    res_vertical, res_horizontal = balance_residuals(eps, T, E_v, k)
    unresolved = ~(np.maximum(res_vertical, res_horizontal) <= _RESIDUAL_LIMIT)
    if unresolved.any():  # e.g. inputs so extreme that double precision cannot hold the state
        _fail(np.flatnonzero(unresolved.ravel()), f.ravel(), gamma.ravel(),
              f"residual of Eqs. (4)-(5) above {_RESIDUAL_LIMIT:g}")
    return HomogeneousState(f, gamma, P, T, E_v, T_v, res_vertical, res_horizontal)


def homogeneous_pressure(params: ModelParameters, gamma, eps, guess=None) -> tuple[np.ndarray, np.ndarray]:
    """(P, x = ln(P/P_sat)) of the homogeneous states at flat arrays gamma and eps = 1/f - 1,
    Newton starting from guess (x of nearby states) where given. For searches that call it at
    many nearby points: no residual check on the way, which the search's own result carries."""
    gamma, eps = np.broadcast_arrays(np.asarray(gamma, dtype=float), np.asarray(eps, dtype=float))
    k = cl.Coefficients.from_parameters(params, gamma)
    log_ratio = _solve_log_ratio(eps, k, 1.0 / (1.0 + eps), gamma, guess)
    return cl.saturation_pressure(eps, k) * np.exp(log_ratio), log_ratio


def _log_slope(eps, log_ratio, k):
    """d ln p / d ln(zeta - 1) at homogeneous states given by (eps, ln(P/P_sat)): implicit
    differentiation of Phi = 0 with complex-step partial derivatives. O(1) everywhere (it
    tends to delta - 1 or 2 delta - 3 at close packing), unlike dp/df, which spans 300 decades."""
    h, h_x = cl.COMPLEX_STEP, cl.COMPLEX_STEP * np.abs(log_ratio)  # x can be as small as -1e-60
    dr_dx = _imbalance_at_ratio(eps, log_ratio + 1j * h_x, k).imag / h_x
    dr_dln_eps = _imbalance_at_ratio(eps * (1 + 1j * h), log_ratio, k).imag / h
    dlnPsat_dln_eps = np.log(cl.saturation_pressure(eps * (1 + 1j * h), k)).imag / h
    return dlnPsat_dln_eps - dr_dln_eps / dr_dx


def _slope(eps, log_ratio, k):
    """dp/df = -(1 + eps)^2 (P/eps) d ln p/d ln eps."""
    P = cl.saturation_pressure(eps, k) * np.exp(log_ratio)
    return -((1 + eps) ** 2) * P / eps * _log_slope(eps, log_ratio, k)


def pressure_slope(params: ModelParameters, f=None, gamma=None, *, eps=None) -> np.ndarray:
    """dp/df along the homogeneous branch at fixed gamma (negative: negative compressibility)."""
    f, gamma, eps, k = _inputs(params, f, gamma, eps)
    return _slope(eps, _log_ratio(f, gamma, eps, k), k)


@dataclass(frozen=True)
class Spinodal:
    """Bulk spinodals dp/df = 0 at each gamma: f, eps = 1/f - 1 and p there.

    exists is False where p(f) has no maximum (gamma at or above the critical point); f,
    eps and p are NaN there, and only there.
    """

    gamma: np.ndarray
    exists: np.ndarray
    f: np.ndarray
    eps: np.ndarray
    p: np.ndarray


def bracketed_in_gamma(function, lo, hi, xtol: float, gamma: np.ndarray, what: str) -> np.ndarray:
    """bracketed_roots over points at the values gamma; a failure names the Gamma where it happened
    and what it means (what: e.g. "spinodal: ... has no sign change ...")."""
    try:
        return bracketed_roots(function, lo, hi, xtol=xtol)
    except ConvergenceError as error:
        point = re.search(r"\(point (\d+)\)", str(error))
        where = f" at gamma = {float(gamma[int(point.group(1))])!r}" if point else ""
        raise ConvergenceError(f"{what}{where} ({error})") from None


DILUTE_LN_EPS = np.log(1e4)  # ln(zeta - 1) of the most dilute gas considered (f = 1e-4); dp/df > 0 there


def _dense_ln_eps(k):
    # As close to close packing as double precision allows: there T ~ eps^(2 delta - 2) when
    # delta > 1 (cold, collision-poor dense gas), kept above ~1e-200. For delta < 1/2 the
    # collision term c theta sqrt(T)/lambda ~ eps^(delta - 1/2) diverges instead: stop at 1e-30.
    return np.where(k.delta > 0.6, -200.0 / np.maximum(2 * k.delta - 1, 1.0), -30.0) * np.log(10.0)


def close_packing_log_slope(params: ModelParameters, gamma=None) -> np.ndarray:
    """d ln p_hom / d ln(zeta - 1) next to close packing (zeta - 1 as small as doubles allow).

    Positive (p_hom falls towards f = 1: a spinodal exists) while delta = delta0/Gamma^2 > 1.
    Asymptotically it is delta - 1 for 1/2 < delta < 2, where collisions are frequent enough to
    hold T at theta E_g/(1 + R/c), and 2 delta - 3 for delta > 2, where they are rare and the
    plate's friction sets T ~ (c theta E_g^(3/2)/(bbar lambda))^2.
    """
    gamma = np.atleast_1d(_check_gamma(params, gamma)).astype(float)
    k = cl.Coefficients.from_parameters(params, gamma)
    eps = np.exp(_dense_ln_eps(k))
    return _log_slope(eps, _solve_log_ratio(eps, k, 1.0 / (1.0 + eps), gamma), k)


def spinodal(params: ModelParameters, gamma=None, xtol: float = 1e-14) -> Spinodal:
    """The maximum of p_hom(f) at each gamma (vectorised), located to xtol in ln(zeta - 1).

    The spinodal is where the homogeneous gas starts to have negative compressibility.
    It exists when p_hom falls towards close packing, i.e. dp/df < 0 as f -> 1.
    """
    gamma = np.atleast_1d(_check_gamma(params, gamma)).astype(float)
    k = cl.Coefficients.from_parameters(params, gamma)
    dense = _dense_ln_eps(k)

    previous = np.full(gamma.size, -1.0)  # the last state of each point starts the next solve

    def log_slope_at(ln_eps, points):
        eps, here = np.exp(ln_eps), k.at(points)
        previous[points] = _solve_log_ratio(eps, here, 1.0 / (1.0 + eps), gamma[points], previous[points])
        return _log_slope(eps, previous[points], here)

    everything = np.arange(gamma.size)
    exists = log_slope_at(dense, everything) > 0
    result = np.full(gamma.size, np.nan)
    if exists.any():
        points = np.flatnonzero(exists)
        lo, hi = dense[points], np.full(points.size, DILUTE_LN_EPS)
        result[points] = bracketed_in_gamma(
            lambda x, active: log_slope_at(x, points[active]), lo, hi, xtol, gamma[points],
            "spinodal: d ln p/d ln(zeta - 1) changes sign nowhere between close packing and f = 1e-4 (p_hom peaks "
            "more dilute than f = 1e-4, or Gamma is at the critical point)")
    eps = np.exp(result)
    p = np.full(gamma.size, np.nan)
    if exists.any():
        p[exists] = homogeneous_state(params, gamma=gamma[exists], eps=eps[exists]).p
    return Spinodal(gamma, exists, 1.0 / (1.0 + eps), eps, p)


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
