"""Coexistence of a dense cluster and the granular gas: the modified area rule, Eq. (8).

A flat front between the dense phase (zeta -> 1) and a gas plateau zeta_g solves
(F zeta')' = Phi(zeta; P). Multiplied by F zeta' and integrated across the front,

    Phi(zeta_g; P) = 0,        W = int_1^{zeta_g} F(zeta; P) Phi(zeta; P) dzeta = 0,

two equations for the coexistence pressure P* and the gas density f_gas = 1/zeta_g at each
Gamma. The first says the gas is a homogeneous state; the second is the area rule.

Quadrature. With eps = zeta - 1 the integrand is finite at eps = 0 but not smooth there
(F ~ eps^(-1/2), Phi ~ eps^(1/2), with fractional powers eps^(delta - 1/2) in Phi), so the
integral over eps in (0, eps_g) uses the tanh-sinh (double-exponential) rule, which is
exponentially convergent for integrands with algebraic end-point behaviour. Its nodes reach
eps ~ 1e-23 eps_g, where the closures are still exact. Level L has 7 * 2^L + 1 nodes; the
error estimate of a result is its change from level L - 1 (the error of level L itself is
far smaller: the rule roughly squares its error per level).

Solution. For every Gamma at once (vectorised): the binodal lies on the gas side of the
spinodal, where the area is negative for a dilute gas and positive at the spinodal itself;
a bracketed search in ln(zeta_g - 1) (with P = p_hom on the way) gives a start, and Newton's
method on the two unknowns (ln(zeta_g - 1), ln P) finishes it, with exact derivatives:
complex-step derivatives of the closures for Phi, and of the integrand for W.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bifurcation.errors import ConvergenceError
from forms import closures as cl
from forms.homogeneous import DILUTE_LN_EPS, Spinodal, bracketed_in_gamma, homogeneous_pressure, spinodal
from forms.parameters import ModelParameters

__all__ = ["AreaRuleSettings", "Binodal", "tanh_sinh", "area", "binodal"]


@dataclass(frozen=True)
class AreaRuleSettings:
    """How the area rule is solved.

    level           tanh-sinh level of the area integral (7 * 2^level + 1 nodes); level 4
                    (113 nodes) is accurate to round-off over the valid range
    bracket_tolerance   accuracy in ln(zeta_g - 1) of the bracketed start
    tolerance       Newton stops when both updates (in ln(zeta_g - 1) and ln P) are below it
    max_iterations  Newton iterations before giving up
    """

    level: int = 4
    bracket_tolerance: float = 1e-3
    tolerance: float = 1e-13
    max_iterations: int = 30


@dataclass(frozen=True)
class Binodal:
    """Coexistence at each gamma (arrays over gamma).

    exists     False where there is no coexistence (gamma at or above the critical point);
               P, f_gas, eps_gas are NaN there and only there
    P          coexistence pressure P*
    f_gas      gas-side binodal 1/zeta_g; eps_gas = zeta_g - 1 keeps its digits near close packing
    f_dense    the dense side, close packing: 1
    area_residual  |W| relative to int |F Phi| at the answer
    error          estimated relative error of (P*, eps_gas): the larger of their first-order
                   change under the rule one level coarser and of the last Newton update
    """

    gamma: np.ndarray
    exists: np.ndarray
    P: np.ndarray
    f_gas: np.ndarray
    eps_gas: np.ndarray
    f_dense: np.ndarray
    area_residual: np.ndarray
    error: np.ndarray
    iterations: int


def tanh_sinh(level: int) -> tuple[np.ndarray, np.ndarray]:
    """Nodes s in (0, 1) and weights of the tanh-sinh rule for int_0^1 g(s) ds, step 2^-level."""
    h = 2.0**-level
    t = np.arange(-3.5, 3.5 + h / 2, h)  # beyond |t| = 3.5 the weights are below 1e-22
    y = 0.5 * np.pi * np.sinh(t)
    nodes = 1.0 / (1.0 + np.exp(-2.0 * y))  # (1 + tanh y)/2 without cancellation near 0
    weights = h * 0.25 * np.pi * np.cosh(t) / np.cosh(y) ** 2
    return nodes, weights


def _area_and_slope(eps_gas, P, k, level):
    """W, int |F Phi| and dW/dP at each point, from one complex evaluation of the integrand."""
    nodes, weights = tanh_sinh(level)
    eps = eps_gas[:, None] * nodes[None, :]
    P_step = (P * (1 + 1j * cl.COMPLEX_STEP))[:, None]
    integrand = cl.flux_coefficient(eps, P_step, k) * cl.source(eps, P_step, k)
    W = eps_gas * (integrand.real @ weights)
    parts = eps_gas * (np.abs(integrand.real) @ weights)
    dW_dP = eps_gas * (integrand.imag @ weights) / (P * cl.COMPLEX_STEP)
    return W, parts, dW_dP


def area(params: ModelParameters, eps_gas, P, gamma=None, level: int = AreaRuleSettings.level):
    """(W, int |F Phi| dzeta): the area integral of Eq. (8) from zeta = 1 to 1 + eps_gas at pressure P.

    Vectorised over eps_gas, P and gamma (broadcast against each other).
    """
    gamma = params.gamma if gamma is None else gamma
    eps_gas, P, gamma = (np.ravel(a).astype(float) for a in np.broadcast_arrays(eps_gas, P, gamma))
    k = cl.Coefficients.from_parameters(params, gamma[:, None])
    W, parts, _ = _area_and_slope(eps_gas, P, k, level)
    return W, parts


def _newton_step(eps, P, k_gas, k_nodes, level):
    """Newton update of (ln eps_g, ln P) for Phi(eps_g; P) = 0 (as the bounded imbalance) and W = 0."""
    h = cl.COMPLEX_STEP
    r = cl.imbalance(eps, P, k_gas)
    dr_dln_eps = cl.imbalance(eps * (1 + 1j * h), P, k_gas).imag / h
    dr_dln_P = cl.imbalance(eps, P * (1 + 1j * h), k_gas).imag / h
    W, parts, dW_dP = _area_and_slope(eps, P, k_nodes, level)
    # dW/d ln eps_g is the integrand at the gas end, eps_g F Phi(eps_g), zero at a solution.
    dW_dln_eps = eps * cl.flux_coefficient(eps, P, k_gas) * cl.source(eps, P, k_gas)
    a, b, c, d = dr_dln_eps, dr_dln_P, dW_dln_eps / parts, dW_dP * P / parts
    determinant = a * d - b * c
    return -(d * r - b * W / parts) / determinant, -(a * W / parts - c * r) / determinant


def _newton(params, gamma, ln_eps, ln_P, settings):
    """Newton's method on (ln eps_g, ln P), every point at once.

    A point stops when its update is below settings.tolerance, or when its updates, already
    below 1e-8, stop shrinking: near the critical point binodal and spinodal merge, dPhi/deps
    vanishes there and round-off sets how far ln eps_g is determined.
    Returns the solution, the last update of each point (its accuracy) and the iterations.
    """
    k_gas = cl.Coefficients.from_parameters(params, gamma)
    k_nodes = cl.Coefficients.from_parameters(params, gamma[:, None])
    ln_eps, ln_P = ln_eps.copy(), ln_P.copy()
    last_step = np.full(gamma.size, np.inf)
    active = np.arange(gamma.size)
    for iteration in range(1, settings.max_iterations + 1):
        step_eps, step_P = _newton_step(np.exp(ln_eps[active]), np.exp(ln_P[active]),
                                        k_gas.at(active), k_nodes.at(active), settings.level)
        ln_eps[active] += step_eps
        ln_P[active] += step_P
        step = np.maximum(np.abs(step_eps), np.abs(step_P))
        stalled = (step <= 1e-8) & (step >= 0.5 * last_step[active])
        done = (step <= settings.tolerance) | stalled
        last_step[active] = step
        active = active[~done]
        if not active.size:
            return ln_eps, ln_P, last_step, iteration
    raise ConvergenceError(f"binodal: Newton did not converge in {settings.max_iterations} iterations at gamma = {float(gamma[active[0]])!r}")


def binodal(params: ModelParameters, gamma=None, settings: AreaRuleSettings = AreaRuleSettings(),
            known_spinodal: Spinodal | None = None) -> Binodal:
    """Coexistence pressure and gas density at each gamma (vectorised; default params.gamma).

    known_spinodal, the spinodal of the same Phi at the same gamma (it does not depend on F,
    so models that differ only in the heat flux share it), saves computing it again.
    """
    # The spinodal only bounds the search (the area is positive there and nearby), so a rough one will do.
    spin = spinodal(params, gamma, xtol=settings.bracket_tolerance) if known_spinodal is None else known_spinodal
    gamma, exists = spin.gamma, spin.exists.copy()
    n = gamma.size
    P, eps_gas = np.full(n, np.nan), np.full(n, np.nan)
    residual, error = np.full(n, np.nan), np.full(n, np.nan)
    iterations = 0
    if exists.any():
        points = np.flatnonzero(exists)
        k_nodes = cl.Coefficients.from_parameters(params, gamma[points, None])
        previous = np.full(points.size, -1.0)  # ln(P/P_sat) of each point's last gas: the next one's start

        def relative_area(ln_eps, active):
            eps = np.exp(ln_eps)
            pressure, previous[active] = homogeneous_pressure(params, gamma[points[active]], eps, previous[active])
            W, parts, _ = _area_and_slope(eps, pressure, k_nodes.at(active), settings.level)
            return W / parts

        # The gas binodal lies within a factor of a few of the spinodal in zeta - 1; where the
        # area has not turned negative by a factor of 4, the search reaches out to f = 1e-4.
        lo = np.log(spin.eps[points])
        hi = np.minimum(lo + np.log(4.0), DILUTE_LN_EPS)
        hi = np.where(relative_area(hi, np.arange(points.size)) < 0, hi, DILUTE_LN_EPS)
        start = bracketed_in_gamma(relative_area, lo, hi, settings.bracket_tolerance, gamma[points],
                                   "binodal: the area changes sign nowhere between the spinodal and f = 1e-4 (the "
                                   "coexisting gas is more dilute than f = 1e-4, or Gamma is at the critical point)")
        start_P, _ = homogeneous_pressure(params, gamma[points], np.exp(start), previous)
        ln_eps, ln_P, newton_error, iterations = _newton(params, gamma[points], start, np.log(start_P), settings)
        eps_gas[points], P[points] = np.exp(ln_eps), np.exp(ln_P)
        # Quadrature error: the first-order change of the answer under the rule one level coarser.
        coarse_eps, coarse_P = _newton_step(eps_gas[points], P[points], cl.Coefficients.from_parameters(params, gamma[points]),
                                            k_nodes, settings.level - 1)
        W, parts = area(params, eps_gas[points], P[points], gamma[points], settings.level)
        residual[points] = np.abs(W) / parts
        quadrature = np.maximum(np.abs(np.expm1(coarse_eps)), np.abs(np.expm1(coarse_P)))
        error[points] = np.maximum(quadrature, newton_error)
    return Binodal(gamma, exists, P, 1.0 / (1.0 + eps_gas), eps_gas, np.where(exists, 1.0, np.nan),
                   residual, error, iterations)
