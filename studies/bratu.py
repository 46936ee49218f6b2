"""The Bratu problem u'' + lambda exp(u) = 0, u = 0 on the boundary, as an engine problem.

Shared by the verification study, the benchmark and the tests. The 1D fold is at
lambda* = 3.513830719125161 on (0, 1); the 2D fold on the unit square at lambda* ~ 6.80812.
"""
from __future__ import annotations

import numpy as np
import ufl
from dolfinx import fem, mesh
from mpi4py import MPI
from petsc4py import PETSc

from bifurcation import _compat
from bifurcation.problem import BifurcationProblem

__all__ = ["bratu_problem", "unit_domain", "LAMBDA_1D"]

LAMBDA_1D = 3.513830719125161  # fold of 1D Bratu on (0, 1), from the exact solution


def unit_domain(cells: int, dim: int, degree: int, comm):
    """The unit interval (dim 1, `cells` cells) or square (dim 2, cells x cells triangles) and P`degree` on it."""
    if dim == 1:
        domain = _compat.interval_mesh(comm, cells, 1.0)
    else:
        domain = _compat.rectangle_mesh(comm, (1.0, 1.0), (cells, cells), diagonal="right")
    return domain, _compat.function_space(domain, ("Lagrange", degree))


def bratu_problem(cells: int, dim: int = 1, degree: int = 1, comm=MPI.COMM_WORLD, lam: float = 0.0,
                  mu: float | None = None) -> BifurcationProblem:
    """Bratu on the unit interval (dim 1, `cells` cells) or square (dim 2, cells x cells), P`degree`.

    With `mu`, a second parameter: u'' + lambda exp(u) + mu = 0 (a uniform source), for fold curves.
    Functionals: `u_mean` = int u dx and `u_l2sq` = int u^2 dx.
    """
    domain, V = unit_domain(cells, dim, degree, comm)
    u, v = fem.Function(V), ufl.TestFunction(V)
    lam_c = fem.Constant(domain, PETSc.ScalarType(lam))
    F = (ufl.inner(ufl.grad(u), ufl.grad(v)) - lam_c * ufl.exp(u) * v) * ufl.dx
    parameters = {"lambda": lam_c}
    if mu is not None:
        parameters["mu"] = fem.Constant(domain, PETSc.ScalarType(mu))
        F = F - parameters["mu"] * v * ufl.dx
    tdim = domain.topology.dim
    domain.topology.create_connectivity(tdim - 1, tdim)
    facets = mesh.exterior_facet_indices(domain.topology)
    dofs = fem.locate_dofs_topological(V, tdim - 1, facets)
    bc = fem.dirichletbc(PETSc.ScalarType(0.0), dofs, V)
    functionals = {"u_mean": u * ufl.dx, "u_l2sq": u * u * ufl.dx}
    return BifurcationProblem(F, u, parameters, bcs=[bc], functionals=functionals)
