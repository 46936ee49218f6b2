"""The homogeneous granular branch as an engine problem: a one-cell mesh, one DG0 unknown.

At uniform density the state is fixed by Phi(1/f; P) = 0. On the engine it is the residual
of a DG0 field w = ln(zeta - 1) on a one-cell mesh (so zeta - 1 = exp(w) stays exact near
close packing), with the normalised imbalance (loss - gain)/(loss + gain) of the horizontal
temperature as residual (same zero set as Phi, bounded by 1 in size). Two formulations:

* `unknown="P"` (default): q = ln P is a global scalar unknown bordered by the mass
  constraint f eps / (1 - f) - 1 = 0 (relative, so that eps = (1 - f)/f holds to round-off
  relative to eps even at eps = 1e-6), and f and Gamma are parameters. Continued in f the
  spinodal (dp/df = 0) is an extremum of the functional p; continued in Gamma at fixed f
  it is a zero of the sensitivity dp/df. Both are events of kind `spinodal`.
* `unknown="f"`: ln P is a parameter and f the functional `filling`; the spinodal is then a fold.

Functionals (per unit volume of the single cell): p, T_h, E_v, eps = zeta - 1 and
filling = 1/zeta (= f, computed from the field).
"""
from __future__ import annotations

import math

import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI
from petsc4py import PETSc

from bifurcation import _compat
from bifurcation.errors import InputError
from bifurcation.events import Extremum, Fold, SensitivityZero
from bifurcation.problem import BifurcationProblem
from forms import closures as cl
from forms.homogeneous import homogeneous_state
from forms.parameters import ModelParameters

__all__ = ["homogeneous_problem", "spinodal_test"]


def homogeneous_problem(params: ModelParameters, f: float, gamma: float | None = None, unknown: str = "P",
                        comm=MPI.COMM_SELF) -> BifurcationProblem:
    """The 0D problem at (f, gamma), its unknowns initialised from the 0D solver's state there.

    Parameters: `f`, `gamma` (unknown="P") or `lnP`, `gamma` (unknown="f"); scalar unknown `lnP`
    in the first case. The default communicator is COMM_SELF: every rank solves the same 0D problem.
    """
    if unknown not in ("P", "f"):
        raise InputError(f"unknown must be 'P' or 'f', got {unknown!r}")
    gamma = params.gamma if gamma is None else gamma
    start = homogeneous_state(params, f, gamma)  # the first guess only; the branch is the engine's
    domain = _compat.interval_mesh(comm, 1, 1.0)
    V = _compat.function_space(domain, ("DG", 0))
    w, v = fem.Function(V), ufl.TestFunction(V)
    eps0 = (1.0 - f) / f
    w.x.array[:] = math.log(eps0)
    constant = lambda value: fem.Constant(domain, PETSc.ScalarType(value))
    gamma_c, lnP = constant(gamma), constant(math.log(float(start.p)))
    eps, P = ufl.exp(w), ufl.exp(lnP)
    k = cl.Coefficients.from_parameters(params, gamma_c)
    gain, loss = cl.heat_rates(eps, P, k)
    residual = (loss - gain) / (loss + gain) * v * ufl.dx
    dx = ufl.dx(domain=domain)
    functionals = {
        "p": P * dx,
        "T_h": cl.temperature(eps, P) * dx,
        "E_v": cl.sqrt_vertical_energy(eps, P, k) ** 2 * dx,
        "filling": 1 / (1 + eps) * dx,
        "eps": eps * dx,
    }
    if unknown == "P":
        f_c = constant(f)
        return BifurcationProblem(residual, w, {"f": f_c, "gamma": gamma_c}, scalars={"lnP": lnP},
                                  constraints=[(f_c * eps / (1 - f_c) - 1) * dx], functionals=functionals)
    return BifurcationProblem(residual, w, {"lnP": lnP, "gamma": gamma_c}, functionals=functionals)


def spinodal_test(parameter: str, unknown: str = "P"):
    """The test function whose zero along a branch continued in `parameter` is the spinodal."""
    if unknown == "f":
        return Fold("spinodal")
    if parameter == "f":
        return Extremum("p", "spinodal")
    return SensitivityZero("p", "f", "spinodal")
