"""Constitutive closures of the quasi-2D model, written once in eps = zeta - 1.

Every function here takes eps = zeta - 1 = n_c/n - 1 (never zeta itself: inside a cluster
eps reaches 1e-30 and 1 + eps == 1 in floating point) and works unchanged on floats, numpy
arrays (real or complex, for complex-step derivatives) and UFL expressions.

The singular factors are never formed separately: lambda ~ eps/2 and T ~ eps near close
packing, so ratios such as T/lambda are written as eps-free expressions and products such
as T^(3/2)/lambda as (T/lambda) * sqrt(T). That keeps every closure finite and correctly
rounded down to eps = 1e-300, where T^(3/2) alone would underflow.
"""
from __future__ import annotations

import dataclasses
import math
import sys
from dataclasses import dataclass
from typing import Any

import numpy

__all__ = [
    "N_C",
    "COMPLEX_STEP",
    "A2",
    "C1",
    "C2",
    "Coefficients",
    "number_density",
    "number_density_slope",
    "mean_free_path",
    "temperature",
    "temperature_slope",
    "pressure",
    "vertical_fraction",
    "bouncing_energy",
    "conductivity",
    "sqrt_vertical_energy",
    "heat_rates",
    "heat_rates_at_ratio",
    "saturation_pressure",
    "imbalance",
    "source",
    "flux_coefficient",
]

N_C = 2.0 / math.sqrt(3.0)  # hexagonal close packing, per d^2
A2 = 1.0 - math.sqrt(3.0 / 8.0)
C1, C2 = 3.8, 4.45  # single-particle bouncing energy fit
_SQRT8_NC = math.sqrt(8.0) * N_C
# Step of complex-step derivatives of these closures: exact to round-off, nothing cancels.
COMPLEX_STEP = 1e-20


def _is_ufl(values) -> bool:
    ufl = sys.modules.get("ufl")
    return ufl is not None and any(isinstance(v, ufl.core.expr.Expr) for v in values)


def _sqrt(*values):
    """sqrt of UFL when any value is a UFL expression, numpy's otherwise."""
    return sys.modules["ufl"].sqrt if _is_ufl(values) else numpy.sqrt


def _exp(*values):
    return sys.modules["ufl"].exp if _is_ufl(values) else numpy.exp


def _theta_over_sqrt_eps(eps, delta):
    """theta/sqrt(eps) = (eps/(1 + eps))^(delta - 1/2) / sqrt(1 + eps), without theta alone.

    In UFL the power is exp((delta - 1/2) ln(eps/(1 + eps))): in a compiled kernel a pow with a
    run-time exponent costs three exp, and its derivative is a second pow, where exp's derivative
    is the exp itself. Its relative error is ~1e-16 |(delta - 1/2) ln(eps)| (8e-15 at eps = 1e-30
    for fig3 at Gamma = 0.9, against 2e-17 for pow).
    """
    if _is_ufl((eps, delta)):
        ufl = sys.modules["ufl"]
        return ufl.exp((delta - 0.5) * ufl.ln(eps / (1 + eps))) / ufl.sqrt(1 + eps)
    return (eps / (1 + eps)) ** (delta - 0.5) / (1 + eps) ** 0.5


def _expm1(*values):
    # UFL has no expm1; there the plain form is the best on offer
    return (lambda x: sys.modules["ufl"].exp(x) - 1) if _is_ufl(values) else numpy.expm1


@dataclass(frozen=True)
class Coefficients:
    """The constants of the closures at one plate acceleration.

    Fields may be floats, numpy arrays (broadcast against eps) or UFL expressions, e.g.
    built from a fem.Constant Gamma so that continuation in Gamma needs no recompilation.
    """

    bbar: Any
    c: Any
    R: Any
    sigma: Any
    a1: Any
    mu0: Any
    delta: Any  # exponent of T_v = (1 - 1/zeta)^delta E_v
    sqrt_Eg: Any  # sqrt of the single-particle bouncing energy E_g(Gamma)

    def at(self, points) -> "Coefficients":
        """The coefficients of some of the points, where delta and sqrt_Eg are arrays over points."""
        return dataclasses.replace(self, delta=self.delta[points], sqrt_Eg=self.sqrt_Eg[points])

    @classmethod
    def from_parameters(cls, params, gamma=None) -> "Coefficients":
        """Coefficients of `params` at `gamma` (default params.gamma; array or UFL allowed)."""
        gamma = params.gamma if gamma is None else gamma
        energy = bouncing_energy(gamma, params.gamma1, params.alpha)
        return cls(
            bbar=params.bbar,
            c=params.c,
            R=params.R,
            sigma=params.sigma,
            a1=params.a1,
            mu0=params.gradient_flux_coefficient,
            delta=params.delta0 / gamma**2,
            sqrt_Eg=_sqrt(energy)(energy),
        )


def bouncing_energy(gamma, gamma1, alpha):
    """E_g(Gamma) = c1 Gamma (Gamma - Gamma_1) / (1 - alpha + c2 (1 - alpha)^2), in g^2/omega^2."""
    return C1 * gamma * (gamma - gamma1) / ((1 - alpha) + C2 * (1 - alpha) ** 2)


def number_density(eps):
    """n = n_c / zeta, per d^2."""
    return N_C / (1 + eps)


def number_density_slope(eps):
    """dn/dzeta."""
    return -N_C / (1 + eps) ** 2


def _mean_free_path_per_eps(eps):
    return (1 + eps) / (_SQRT8_NC * (1 + eps - A2))


def mean_free_path(eps):
    """lambda = zeta (zeta - 1) / (sqrt(8) n_c (zeta - a2)), in d; tends to eps/2."""
    return eps * _mean_free_path_per_eps(eps)


def _temperature_per_eps(eps):
    return (1 + eps) / (N_C * (2 + eps))


def temperature(eps, P):
    """T(zeta; P) = P zeta (zeta - 1) / (n_c (zeta + 1)): the temperature at pressure P."""
    return P * eps * _temperature_per_eps(eps)


def temperature_slope(eps, P):
    """dT/dzeta at fixed P."""
    return P * (2 + 4 * eps + eps**2) / (N_C * (2 + eps) ** 2)


def pressure(eps, T):
    """Equation of state p = n T (zeta + 1) / (zeta - 1)."""
    return number_density(eps) * T * (2 + eps) / eps


def vertical_fraction(eps, delta):
    """T_v / E_v = (1 - 1/zeta)^delta."""
    return (eps / (1 + eps)) ** delta  # <= 1: no overflow of eps**delta in a dilute gas at large delta


class _Kinetics:
    """T and the collision-rate factors at (eps, P), each formed without its singular parts."""

    def __init__(self, eps, P):
        sqrt = _sqrt(eps, P)
        lambda_per_eps = _mean_free_path_per_eps(eps)
        self.T_per_eps = P * _temperature_per_eps(eps)
        self.sqrt_eps = sqrt(eps)
        self.T = self.T_per_eps * eps
        self.sqrt_T = sqrt(self.T_per_eps) * self.sqrt_eps
        self.T_over_lambda = self.T_per_eps / lambda_per_eps
        # sqrt(T)/lambda ~ eps^(-1/2), and the same times sqrt(eps), which stays O(1)
        self.sqrt_T_over_lambda_sqrt_eps = sqrt(self.T_per_eps) / lambda_per_eps
        self.sqrt_T_over_lambda = self.sqrt_T_over_lambda_sqrt_eps / self.sqrt_eps


def conductivity(eps, P, k: Coefficients):
    """kappa = sigma n (a1 lambda + 1)^2 sqrt(T) / lambda."""
    kin = _Kinetics(eps, P)
    return k.sigma * number_density(eps) * (k.a1 * mean_free_path(eps) + 1) ** 2 * kin.sqrt_T_over_lambda


def _vertical_balance(eps, P, k: Coefficients, kin: _Kinetics, excess_fraction=None):
    """s = sqrt(E_v) and d = sqrt(E_g) - s from Eq. (4), each without cancellation.

    Eq. (4) is a s^2 + bbar s - q = 0 with a = c theta sqrt(T)/lambda, q = bbar sqrt(E_g) + c T^(3/2)/lambda.
    In d it reads a d^2 - (2 a sqrt(E_g) + bbar) d + c sqrt(T)/lambda (theta E_g - T) = 0, whose
    discriminant is again bbar^2 + 4 a q: both roots come from sums of positive terms, except
    theta E_g - T, which is the physics (d = 0 exactly where T = theta E_g). When the caller
    knows excess_fraction = 1 - T/(theta E_g) better than T and theta E_g themselves (see
    heat_rates_at_ratio), it is used instead of that subtraction.
    theta sqrt(T)/lambda is assembled as eps^(delta - 1/2) so that neither theta nor 1/lambda is formed alone.
    """
    theta_over_sqrt_eps = _theta_over_sqrt_eps(eps, k.delta)
    a = k.c * theta_over_sqrt_eps * kin.sqrt_T_over_lambda_sqrt_eps
    q = k.bbar * k.sqrt_Eg + k.c * kin.T_over_lambda * kin.sqrt_T
    root = _sqrt(a, q)(k.bbar**2 + 4 * a * q)
    s = 2 * q / (k.bbar + root)
    if excess_fraction is None:  # (theta E_g - T)/sqrt(eps)
        excess_over_sqrt_eps = theta_over_sqrt_eps * k.sqrt_Eg**2 - kin.T_per_eps * kin.sqrt_eps
    else:
        excess_over_sqrt_eps = theta_over_sqrt_eps * k.sqrt_Eg**2 * excess_fraction
    d = 2 * k.c * kin.sqrt_T_over_lambda_sqrt_eps * excess_over_sqrt_eps / (2 * a * k.sqrt_Eg + k.bbar + root)
    return s, d


def sqrt_vertical_energy(eps, P, k: Coefficients):
    """s = sqrt(E_v), the positive root of Eq. (4) in its cancellation-free form."""
    return _vertical_balance(eps, P, k, _Kinetics(eps, P))[0]


def heat_rates(eps, P, k: Coefficients, excess_fraction=None):
    """(gain, loss) of the horizontal temperature per particle, Eq. (5) without conduction.

    gain = bbar (sqrt(E_g) - sqrt(E_v)), the plate's net input, which by Eq. (4) is the net
    transfer c sqrt(T) (T_v - T)/lambda from the vertical degree of freedom;
    loss = R T^(3/2)/lambda + bbar T / sqrt(E_v) (inelastic collisions and plate friction).
    Neither contains the collision rate c sqrt(T)/lambda times T or T_v separately: near close
    packing those are huge and nearly equal, and their difference would be round-off.
    excess_fraction, if given, is 1 - T/(theta E_g) known to more digits than P (see heat_rates_at_ratio).
    """
    kin = _Kinetics(eps, P)
    s, d = _vertical_balance(eps, P, k, kin, excess_fraction)
    gain = k.bbar * d
    loss = k.R * kin.T_over_lambda * kin.sqrt_T + k.bbar * kin.T / s
    return gain, loss


def saturation_pressure(eps, k: Coefficients):
    """P_sat, the pressure at which T = theta E_g: there Eq. (4) gives E_v = E_g and the plate's
    net input vanishes (Phi > 0). Formed without theta alone, which can underflow."""
    theta_over_eps = (eps / (1 + eps)) ** (k.delta - 1) / (1 + eps)
    return theta_over_eps * k.sqrt_Eg**2 / _temperature_per_eps(eps)


def heat_rates_at_ratio(eps, log_ratio, k: Coefficients):
    """heat_rates at the pressure P = P_sat exp(log_ratio), i.e. T = theta E_g exp(log_ratio).

    Near close packing with R = 0 the homogeneous state has T within a relative 1e-60 of
    theta E_g: no double P resolves it, but log_ratio does, and theta E_g - T = -theta E_g
    expm1(log_ratio) keeps all its digits. Returns (gain, loss, P).
    """
    expm1 = _expm1(eps, log_ratio)
    P = saturation_pressure(eps, k) * _exp(eps, log_ratio)(log_ratio)
    gain, loss = heat_rates(eps, P, k, excess_fraction=-expm1(log_ratio))
    return gain, loss, P


def imbalance(eps, P, k: Coefficients):
    """(loss - gain) / (loss + gain) of the horizontal temperature, in (-1, 1) where T <= theta E_g.

    Zero exactly where Phi is; the bounded form is what root finders in P want.
    """
    gain, loss = heat_rates(eps, P, k)
    return (loss - gain) / (loss + gain)


def source(eps, P, k: Coefficients):
    """Phi(zeta; P) = n [R T^(3/2)/lambda + bbar (T/s + s - sqrt(E_g))], right side of div(F grad zeta) = Phi."""
    gain, loss = heat_rates(eps, P, k)
    return number_density(eps) * (loss - gain)


def flux_coefficient(eps, P, k: Coefficients):
    """F(zeta; P) = kappa dT/dzeta (+ mu dn/dzeta with the density-gradient flux); F grad zeta is minus the heat flux."""
    F = conductivity(eps, P, k) * temperature_slope(eps, P)
    if isinstance(k.mu0, (int, float)) and k.mu0 == 0:
        return F
    kin = _Kinetics(eps, P)
    mu = k.mu0 * (mean_free_path(eps) + 1) ** 2 * kin.T_over_lambda * kin.sqrt_T
    return F + mu * number_density_slope(eps)
