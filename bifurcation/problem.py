"""The problem handed to the engine, after defcon's `BifurcationProblem`.

A problem is a residual form F(u, s; p) v dx for a field unknown `u` (a `fem.Function`),
optional global scalar unknowns `s` (each a `fem.Constant`, with one integral constraint
G_j(u, s; p) = 0 per scalar), parameters `p` (`fem.Constant`s), Dirichlet conditions and
optional functionals (rank-0 forms) reported along branches. Every derivative the engine
needs comes from `ufl.derivative` (in u) or `ufl.diff` (in a constant), compiled once.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence

import numpy as np
import ufl
from dolfinx import fem
from ufl.algorithms.map_integrands import map_integrands

from bifurcation import _compat
from bifurcation.errors import InputError

__all__ = ["BifurcationProblem", "diff_constant", "scaled_form"]


def diff_constant(form: ufl.Form, constant: fem.Constant) -> ufl.Form:
    """d form / d constant, symbolically: the constant is wrapped as a `ufl.variable`.

    UFL 2022.2 cannot take `ufl.derivative` with respect to a Constant; `ufl.diff` with
    respect to a variable is exact and works the same in later versions.
    """
    variable = ufl.variable(constant)
    return map_integrands(lambda integrand: ufl.diff(ufl.replace(integrand, {constant: variable}), variable), form)


def scaled_form(form: ufl.Form, factor) -> ufl.Form:
    """factor * form, integrand by integrand (factor a UFL expression, e.g. a Constant)."""
    return map_integrands(lambda integrand: factor * integrand, form)


def _compiled(form: ufl.Form | None, options: dict):
    if form is None or form.empty():
        return None
    return _compat.compile_form(form, options.get("form_compiler_options"), options.get("jit_options"))


@dataclass
class BifurcationProblem:
    """F(u, s; p) = 0 with constraints G(u, s; p) = 0, ready for continuation.

    residual     rank-1 UFL form (test function in the space of u)
    u            the field unknown; its current value is the initial guess
    parameters   name -> fem.Constant (scalar); any of them can be continued
    bcs          Dirichlet conditions on u (their values must not depend on parameters)
    scalars      name -> fem.Constant: global scalar unknowns (e.g. a pressure)
    constraints  one rank-0 form per scalar unknown, G_j = 0 at a solution
    functionals  name -> rank-0 form, evaluated (globally) at each point of a branch
    mass         optional rank-2 form M(du, v): the time-derivative term of M du/dt = -F, positive
                 on the field; stability is the spectrum of -d(F, G)/d(u, s) against diag(M, 0)
    inner_product  optional rank-2 form: the field's inner product in which eigenvectors are normalised
    observables  optional callable returning {name: float} (global, the same on every rank) at the
                 loaded state: quantities that are not integrals, such as a field's minimum
    compile_options  optional {"form_compiler_options": {...}, "jit_options": {...}} for every form
    """

    residual: ufl.Form
    u: fem.Function
    parameters: Mapping[str, fem.Constant]
    bcs: Sequence = ()
    scalars: Mapping[str, fem.Constant] = field(default_factory=dict)
    constraints: Sequence[ufl.Form] = ()
    functionals: Mapping[str, ufl.Form] = field(default_factory=dict)
    mass: ufl.Form | None = None
    inner_product: ufl.Form | None = None
    observables: Callable[[], dict] | None = None
    compile_options: dict = field(default_factory=dict)

    def __post_init__(self):
        if len(self.constraints) != len(self.scalars):
            raise InputError(f"{len(self.scalars)} scalar unknowns need as many constraints, got {len(self.constraints)}")
        for name, constant in {**self.parameters, **self.scalars}.items():
            if np.asarray(constant.value).size != 1:
                raise InputError(f"parameter or scalar {name!r} must be a scalar fem.Constant")
        overlap = set(self.parameters) & set(self.scalars)
        if overlap:
            raise InputError(f"names used both as parameter and scalar unknown: {sorted(overlap)}")
        self.bcs = list(self.bcs)
        self.comm = self.u.function_space.mesh.comm
        self.x = _compat.petsc_vector(self.u)
        self._cache: dict = {}
        m = len(self.scalars)
        self.jacobian = self._form(("J",))
        self.F = self._form(("F",))
        self.G = [self._form(("G", j)) for j in range(m)]
        self.G_u = [self._form(("G_u", j)) for j in range(m)]
        self.G_s = np.array([[self._form(("G_s", j, k)) for k in range(m)] for j in range(m)],
                            dtype=object).reshape(m, m)
        self.F_s = [self._form(("F_s", k)) for k in range(m)]

    def linearisation(self, key: tuple) -> ufl.Form:
        """The UFL form of one piece of a Newton iteration, the single definition that the compiled
        forms (`_form`) and the fused pass (`bifurcation.fused`) share. `key`: ("F",), ("J",),
        ("G", j), ("G_u", j), ("G_s", j, k), ("F_s", k), ("F_p", name) or ("G_p", name, j); j a
        constraint, k a scalar unknown, name a parameter."""
        kind, *index = key
        scalars = list(self.scalars.values())
        if kind == "F":
            return self.residual
        if kind == "J":
            return ufl.derivative(self.residual, self.u, ufl.TrialFunction(self.u.function_space))
        if kind == "F_s":
            return diff_constant(self.residual, scalars[index[0]])
        if kind == "F_p":
            return diff_constant(self.residual, self.constant(index[0]))
        if kind == "G":
            return self.constraints[index[0]]
        if kind == "G_u":
            return ufl.derivative(self.constraints[index[0]], self.u, ufl.TestFunction(self.u.function_space))
        if kind == "G_s":
            return diff_constant(self.constraints[index[0]], scalars[index[1]])
        if kind == "G_p":
            return diff_constant(self.constraints[index[1]], self.constant(index[0]))
        raise KeyError(key)

    @property
    def scalar_names(self) -> list[str]:
        return list(self.scalars)

    @property
    def n_scalars(self) -> int:
        return len(self.scalars)

    def size(self) -> int:
        """Global number of degrees of freedom of the field."""
        return self.x.getSize()

    def _form(self, key, build=None):
        """The compiled form of `key`: `linearisation(key)`, or build() for the forms outside it."""
        if key not in self._cache:
            self._cache[key] = _compiled(self.linearisation(key) if build is None else build(), self.compile_options)
        return self._cache[key]

    def constant(self, name: str) -> fem.Constant:
        if name in self.parameters:
            return self.parameters[name]
        if name in self.scalars:
            return self.scalars[name]
        raise InputError(f"unknown parameter {name!r}; the problem has {sorted(self.parameters)}")

    def bilinear(self, name: str):
        """The compiled `mass` or `inner_product` form (None if the problem has none)."""
        return self._form((name,), lambda: getattr(self, name))

    def parameter_forms(self, name: str):
        """Compiled (dF/dp, [dG_j/dp]) for parameter `name` (None where identically zero)."""
        self.constant(name)  # an unknown name is an InputError, before any compilation
        return self._form(("F_p", name)), [self._form(("G_p", name, j)) for j in range(len(self.constraints))]

    def functional_forms(self, name: str):
        """Compiled (g, dg/du as rank-1 form, [dg/ds_k], {parameter: dg/dp})."""
        g = self.functionals[name]
        v = ufl.TestFunction(self.u.function_space)
        value = self._form(("g", name), lambda: g)
        g_u = self._form(("g_u", name), lambda: ufl.derivative(g, self.u, v))
        g_s = [self._form(("g_s", name, k), lambda c=c: diff_constant(g, c)) for k, c in enumerate(self.scalars.values())]
        g_p = {p: self._form(("g_p", name, p), lambda c=c: diff_constant(g, c)) for p, c in self.parameters.items()}
        return value, g_u, g_s, g_p

    # Values of the unknowns and parameters, as the engine sees them.
    def get_scalars(self) -> np.ndarray:
        return np.array([float(np.asarray(c.value)) for c in self.scalars.values()])

    def set_scalars(self, values) -> None:
        for c, value in zip(self.scalars.values(), np.atleast_1d(values)):
            c.value = value

    def get_parameter(self, name: str) -> float:
        return float(np.asarray(self.constant(name).value))

    def set_parameter(self, name: str, value: float) -> None:
        self.constant(name).value = value
