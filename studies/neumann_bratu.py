"""Neumann Bratu with a mean constraint: bordered systems whose field block J can be exactly singular.

    -u'' - lambda exp(u) + P = 0 on (0, 1) (or the unit square), u' = 0 on the boundary,
    int (u - mean) dx = 0, P a global scalar unknown.

Every constant u = mean with P = lambda exp(mean) is a solution. There J = K - lambda exp(mean) M
(K the Neumann stiffness, M the mass matrix): at lambda = 0 it is K itself, exactly singular with
the constants as null vectors, while the bordered system with the P column and the mean row is
regular (the classic saddle point of the Neumann problem). It is the situation of a spatial
homogeneous branch at the bulk spinodal. At lambda = 1, J is regular (indefinite: the uniform
mode has eigenvalue -exp(mean) < 0 < pi^2). Shared by the bordered-solve tests and benchmark.
"""
from __future__ import annotations

import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI
from petsc4py import PETSc

from bifurcation.problem import BifurcationProblem
from studies.bratu import unit_domain

__all__ = ["neumann_bratu_problem"]


def neumann_bratu_problem(cells: int, dim: int = 1, degree: int = 1, comm=MPI.COMM_WORLD, lam: float = 0.0,
                          mean: float = 0.5) -> BifurcationProblem:
    """The problem at its uniform solution u = mean, P = lambda exp(mean) (`cells` per side in 2D)."""
    domain, V = unit_domain(cells, dim, degree, comm)
    u, v = fem.Function(V), ufl.TestFunction(V)
    u.x.array[:] = mean
    lam_c = fem.Constant(domain, PETSc.ScalarType(lam))
    P = fem.Constant(domain, PETSc.ScalarType(lam * np.exp(mean)))
    mean_c = fem.Constant(domain, PETSc.ScalarType(mean))
    F = (ufl.inner(ufl.grad(u), ufl.grad(v)) - lam_c * ufl.exp(u) * v + P * v) * ufl.dx
    return BifurcationProblem(F, u, {"lambda": lam_c, "mean": mean_c}, scalars={"P": P},
                              constraints=[(u - mean_c) * ufl.dx])
