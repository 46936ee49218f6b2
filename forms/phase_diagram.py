"""The phase diagram in the (f, Gamma) plane (paper Fig. 3): Gamma_1, binodals, spinodal, critical point.

The critical point. Near close packing the collision rate c sqrt(T)/lambda diverges while
delta = delta0/Gamma^2 < 2, and holds the temperature at T = theta E_g/(1 + R/c), theta =
(zeta - 1)^delta: then p_hom ~ (zeta - 1)^(delta - 1). It falls towards f = 1 (negative
compressibility next to close packing) while delta > 1 and rises when delta < 1. The spinodal
therefore reaches f = 1 exactly where delta = 1, i.e. Gamma_c = sqrt(delta0), and the binodal,
squeezed between it and close packing, ends there too; with T ~ P (zeta - 1)/(2 n_c) the
critical pressure is p_c = 2 n_c E_g(Gamma_c) / (1 + R/c).
The toolkit locates Gamma_c numerically, as the Gamma where the close-packing limit of
d ln p_hom / d ln(zeta - 1) changes sign, and compares it with these formulas.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from forms import closures as cl
from forms.area_rule import AreaRuleSettings, Binodal, binodal
from forms.homogeneous import close_packing_log_slope, homogeneous_state, spinodal
from forms.parameters import ModelParameters

__all__ = ["CriticalPoint", "critical_point", "PhaseDiagram", "phase_diagram", "VARIANTS"]

# Distance from the ends of (Gamma_1, Gamma_c) of the first and last points of the curves.
END_OFFSET = 1e-6
# Models of the paper's Fig. 3, each a change to the model the user chose.
VARIANTS = {
    "R = 0": {"R": 0.0},
    "with density-gradient flux": {"gradient_flux": True},
}


@dataclass(frozen=True)
class CriticalPoint:
    """Where binodal and spinodal meet: Gamma_c, f = 1 (close packing), pressure p_c.

    gamma and p are located numerically; gamma_formula and p_formula are sqrt(delta0) and
    2 n_c E_g(Gamma_c)/(1 + R/c) (module docstring), kept for comparison.
    """

    gamma: float
    f: float
    p: float
    gamma_formula: float
    p_formula: float


def critical_point(params: ModelParameters) -> CriticalPoint:
    from scipy.optimize import brentq

    formula = float(np.sqrt(params.delta0))
    # Searched where 3/4 < delta < 3/2: well inside delta > 1/2, where the close-packing limit
    # of Eq. (4) is regular (for delta < 1/2, c theta sqrt(T)/lambda diverges at zeta = 1).
    lo = max(params.gamma1 + END_OFFSET, np.sqrt(params.delta0 / 1.5))
    hi = max(lo + END_OFFSET, np.sqrt(params.delta0 / 0.75))
    slope = lambda g: float(close_packing_log_slope(params, g)[0])  # a 1-array: float() of it is deprecated
    slope_lo, slope_hi = slope(lo), slope(hi)
    if slope_lo > 0 > slope_hi:
        gamma = brentq(slope, lo, hi, xtol=1e-15, rtol=1e-15)
        p = float(homogeneous_state(params, gamma=gamma, eps=1e-200).p)
    else:
        gamma = p = float("nan")
    energy = cl.bouncing_energy(formula, params.gamma1, params.alpha) if formula > params.gamma1 else float("nan")
    return CriticalPoint(gamma, 1.0, p, formula, 2 * cl.N_C * energy / (1 + params.R / params.c))


@dataclass(frozen=True)
class PhaseDiagram:
    """Curves of the model and its VARIANTS over gamma in (gamma1, min(gamma_c, gamma_max))."""

    params: ModelParameters
    critical: CriticalPoint
    gamma: np.ndarray
    spinodal_f: np.ndarray
    spinodal_p: np.ndarray
    spinodal_eps: np.ndarray
    binodal: Binodal
    variants: dict

    @property
    def f_c(self) -> float | None:
        """Lowest filling fraction with coexistence: the binodal at the smallest gamma (None: no coexistence)."""
        return float(np.min(self.binodal.f_gas[self.binodal.exists])) if self.binodal.exists.any() else None

    def as_dict(self) -> dict:
        crit = self.critical
        formula = {key: value if np.isfinite(value) else None
                   for key, value in (("gamma_formula", crit.gamma_formula), ("p_formula", crit.p_formula))}
        return {
            "gamma1": self.params.gamma1,
            "critical": {"gamma": crit.gamma, "f": crit.f, "p": crit.p, **formula} if np.isfinite(crit.gamma) else None,
            "f_c": self.f_c,
            "binodal": _curve(self.binodal),
            "spinodal": {"gamma": self.gamma, "f": self.spinodal_f, "p": self.spinodal_p, "eps": self.spinodal_eps},
            "variants": {name: {"params": _model(params), "binodal": _curve(curve)}
                         for name, (params, curve) in self.variants.items()},
            "params": _model(self.params),
        }


def _model(params: ModelParameters) -> dict:
    # The diagram spans Gamma: the model's own gamma does not enter it and is not reported.
    return {key: value for key, value in params.as_dict().items() if key != "gamma"}


def _curve(b: Binodal) -> dict:
    keep = b.exists
    return {"gamma": b.gamma[keep], "f": b.f_gas[keep], "p": b.P[keep], "eps_gas": b.eps_gas[keep],
            "error": b.error[keep], "area_residual": b.area_residual[keep]}


def gamma_samples(params: ModelParameters, top: float, points: int) -> np.ndarray:
    """points values of gamma from gamma1 + END_OFFSET to top - END_OFFSET, crowded at both ends."""
    lo, hi = params.gamma1 + END_OFFSET, top - END_OFFSET
    return lo + (hi - lo) * 0.5 * (1 - np.cos(np.pi * np.linspace(0.0, 1.0, points)))


def phase_diagram(params: ModelParameters, gamma_max: float | None = None, points: int = 100,
                  settings: AreaRuleSettings = AreaRuleSettings()) -> PhaseDiagram:
    crit = critical_point(params)
    gamma = np.empty(0)  # no critical point: no negative compressibility, no coexistence at any Gamma
    if np.isfinite(crit.gamma):
        top = crit.gamma if gamma_max is None else min(gamma_max, crit.gamma)
        if top - params.gamma1 > 2 * END_OFFSET:
            gamma = gamma_samples(params, top, points)
    spin = spinodal(params, gamma)
    main = binodal(params, gamma, settings, known_spinodal=spin)
    variants = {}
    for name, change in VARIANTS.items():
        variant = params.replace(**change)
        # The heat flux enters F only, not Phi: the spinodal is shared then.
        shares_phi = variant.replace(gradient_flux=params.gradient_flux, mu0=params.mu0) == params
        curve = binodal(variant, gamma, settings, known_spinodal=spin if shares_phi else None)
        variants[name] = (variant, curve)
    return PhaseDiagram(params, crit, gamma, spin.f, spin.p, spin.eps, main, variants)
