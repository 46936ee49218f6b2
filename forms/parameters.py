"""Model parameters of the quasi-2D granular monolayer, their presets and valid ranges.

Everything is dimensionless (lengths in particle diameters, energies in g^2/omega^2),
as in the paper's Eqs. (4)-(5); see docs/theory.md.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from bifurcation.errors import InputError

__all__ = [
    "ModelParameters",
    "ParameterError",
    "PRESETS",
    "preset",
    "bbar_from_experiment",
    "check_filling_fraction",
    "GRAVITY",
    "ALLOWED_RANGES",
    "LARGEST_GAMMA",
    "EXPERIMENTS",
]

GRAVITY = 9.80665  # m/s^2
# Magnitudes beyond these make the state over- or underflow in double precision.
_SMALLEST, _LARGEST = 1e-100, 1e100
# Gamma is squared and cubed on the way (E_g ~ Gamma^2, the collision rates ~ T^(3/2)): states
# stay finite to Gamma ~ 1e60 and overflow by 1e80; the bound keeps a margin for the other constants.
LARGEST_GAMMA = 1e50


class ParameterError(InputError):
    """A model input outside its valid range; names the parameter, its value and the range."""

    def __init__(self, name: str, value, allowed: str):
        self.name, self.value, self.allowed = name, value, allowed
        super().__init__(f"{name} = {value!r} is outside the allowed range: {allowed}")

    def for_option(self, option: str) -> str:
        return f"{option} {self.value!r} is outside the allowed range: {self.allowed}"


@dataclass(frozen=True)
class ModelParameters:
    """Constants of Eqs. (4)-(5) plus the optional density-gradient heat flux.

    gamma     plate acceleration Gamma (dimensionless), must exceed gamma1
    gamma1    detachment threshold of a single bouncing particle
    bbar      plate-dissipation rate, B d omega^2 / g^2
    delta0    T_v = (1 - 1/zeta)^delta E_v with delta = delta0 / Gamma^2
    R         inelastic particle-particle loss rate, 2 mu (1 - r) / gamma (0: elastic)
    alpha     particle-plate restitution coefficient (enters E_g)
    c, a1, sigma   order-unity constants of the collision term and the conductivity
    gradient_flux  switch on the density-gradient heat flux -mu grad n
    mu0       its prefactor; None means the default 0.5 (1 - r^2), r = 1 - R / sqrt(pi/2)
    """

    gamma: float = 0.9
    gamma1: float = 0.6
    bbar: float = 0.9736
    delta0: float = 1.34
    R: float = 0.0885
    alpha: float = 0.9
    c: float = 1.0
    a1: float = 1.0
    sigma: float = 1.0
    gradient_flux: bool = False
    mu0: Optional[float] = None

    def __post_init__(self):
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if field.name == "gradient_flux":
                if not isinstance(value, bool):
                    raise ParameterError(field.name, value, "True or False")
                continue
            if field.name == "mu0" and value is None:
                continue
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ParameterError(field.name, value, "a finite number")
            if not (value == 0 or _SMALLEST <= abs(value) <= _LARGEST):
                raise ParameterError(field.name, value, f"{_SMALLEST:g} <= |{field.name}| <= {_LARGEST:g} (or 0), "
                                     "so that the state fits in double precision")
        values = dataclasses.asdict(self)
        for name, (holds, allowed) in _CHECKS.items():
            if values[name] is not None and not holds(self):
                raise ParameterError(name, values[name], allowed.format(**values))

    @property
    def gradient_flux_coefficient(self) -> float:
        """mu0 of the density-gradient heat flux, 0 when the term is switched off."""
        if not self.gradient_flux:
            return 0.0
        if self.mu0 is not None:
            return self.mu0
        restitution = 1.0 - self.R / math.sqrt(math.pi / 2.0)
        return 0.5 * (1.0 - restitution**2)

    def replace(self, **changes) -> "ModelParameters":
        """A copy with some fields changed, validated again."""
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict:
        data = dataclasses.asdict(self)
        data["mu0"] = self.gradient_flux_coefficient
        return data


# name: (test, allowed range); the range texts are also the command line's help.
_CHECKS = {
    "gamma1": (lambda p: p.gamma1 >= 0, "gamma1 >= 0"),
    "gamma": (lambda p: p.gamma1 < p.gamma <= LARGEST_GAMMA, "gamma1 = {gamma1!r} < gamma <= %g" % LARGEST_GAMMA),
    "bbar": (lambda p: p.bbar > 0, "bbar > 0"),
    "delta0": (lambda p: p.delta0 > 0, "delta0 > 0"),
    "R": (lambda p: p.R >= 0, "R >= 0"),
    "alpha": (lambda p: 0 < p.alpha < 1, "0 < alpha < 1"),
    "c": (lambda p: p.c > 0, "c > 0"),
    "a1": (lambda p: p.a1 >= 0, "a1 >= 0"),
    "sigma": (lambda p: p.sigma > 0, "sigma > 0"),
    "mu0": (lambda p: p.mu0 >= 0, "mu0 >= 0"),
}
ALLOWED_RANGES = {name: allowed.replace(" = {gamma1!r}", "") for name, (_, allowed) in _CHECKS.items()}
# Below 1e-100 the dilute gas's pressure (~ f^3) leaves double precision.
ALLOWED_RANGES["f"] = "%g <= f < 1" % _SMALLEST


def check_filling_fraction(f) -> None:
    """Raise ParameterError unless every f satisfies 1e-100 <= f < 1."""
    values = np.asarray(f, dtype=float)
    bad = ~((values >= _SMALLEST) & (values < 1))
    if bad.any():
        raise ParameterError("f", float(values[bad].flat[0]), ALLOWED_RANGES["f"])


def bbar_from_experiment(nu: float, d: float, alpha: float, g: float = GRAVITY) -> float:
    """bbar = (1 - alpha^2) d omega^2 / (2 sqrt(2) g), omega = 2 pi nu; nu in Hz, d in m."""
    omega = 2.0 * math.pi * nu
    return (1.0 - alpha**2) * d * omega**2 / (2.0 * math.sqrt(2.0) * g)


# The paper's printed values; the experiment behind each (nu, d, alpha) is in EXPERIMENTS.
PRESETS = {
    "fig1": ModelParameters(gamma=0.9, gamma1=0.6, bbar=0.4335, delta0=1.85, R=0.0885, alpha=0.9),
    "fig2": ModelParameters(gamma=0.9, gamma1=0.6, bbar=0.9736, delta0=1.34, R=0.0885, alpha=0.9),
    "fig3": ModelParameters(gamma=0.9, gamma1=0.6, bbar=0.9736, delta0=1.34, R=0.0885, alpha=0.9),
}
EXPERIMENTS = {"fig1": (40.0, 1e-3, 0.9), "fig2": (60.0, 1e-3, 0.9), "fig3": (60.0, 1e-3, 0.9)}


def preset(name: str, **overrides) -> ModelParameters:
    """The named preset with some fields overridden (None values are ignored)."""
    if name not in PRESETS:
        raise ParameterError("preset", name, "one of " + ", ".join(sorted(PRESETS)))
    changes = {key: value for key, value in overrides.items() if value is not None}
    return PRESETS[name].replace(**changes)
