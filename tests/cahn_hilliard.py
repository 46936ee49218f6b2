"""Steady Cahn-Hilliard on [0, L] with a mass constraint, a pitchfork problem with known answers.

    -eps^2 u'' + u^3 - u - mu = 0,  u'(0) = u'(L) = 0,  mean(u) = m,

mu a scalar unknown (the chemical potential), m the continued parameter. The homogeneous state
u = m, mu = m^3 - m loses stability to cos(pi x/L) where eps^2 (pi/L)^2 + 3 m^2 - 1 = 0.

Normal form (Landau expansion of the free energy int eps^2/2 u'^2 + u^4/4 - u^2/2 with
u = m + a cos(k x) + b cos(2 k x), b eliminated): at the branch point, with f(u) = u^4/4 - u^2/2,

    E = E_0 + (a^2/4) (eps^2 k^2 + f''(m)) + q a^4,   q = (f'''' + f'''^2 / (3 f''))/64,

so the pitchfork is supercritical where q > 0, i.e. m^2 < 1/5, and on the new branch
a^2 = -(eps^2 k^2 + f''(m)) / (8 q), that is a^2 = -6 m_c (m - m_c) / (8 q) to first order.
The gradient flow in L2 (mass form u v) makes the bordered operator symmetric. With `weighted`,
the equation is tested with w v, w = 2 + cos(2 pi x/L) (Petrov-Galerkin, as the granular model's
row scaling): the same continuous solutions and crossings, a non-symmetric bordered operator,
so that the eigen-analysis counts by its window instead of by inertia. w is mirror-symmetric,
so the two halves of the pitchfork stay mirror images.
"""
from __future__ import annotations

import math

import ufl
from dolfinx import fem
from mpi4py import MPI
from petsc4py import PETSc

from bifurcation import _compat
from bifurcation.problem import BifurcationProblem


def critical_mass(eps: float, length: float) -> float:
    """The (negative) mean m_c < 0 of the first branch point: eps^2 (pi/L)^2 = 1 - 3 m_c^2."""
    return -math.sqrt((1.0 - (eps * math.pi / length) ** 2) / 3.0)


def quartic_coefficient(m: float) -> float:
    d2, d3, d4 = 3 * m**2 - 1, 6 * m, 6.0
    return (d4 + d3**2 / (3 * d2)) / 64


def amplitude_slope(m_c: float) -> float:
    """d(a^2)/dm on the new branch at the branch point (a the cos(pi x/L) coefficient)."""
    return -6 * m_c / (8 * quartic_coefficient(m_c))


def cahn_hilliard(cells: int, eps: float, m: float, length: float = 1.0, degree: int = 1, weighted: bool = False,
                  comm=MPI.COMM_WORLD) -> BifurcationProblem:
    """The problem at mean m, loaded with the homogeneous state. Functionals: a1, a2 (the cos(pi x/L)
    and cos(2 pi x/L) coefficients of u - m) and `mean`."""
    mesh = _compat.interval_mesh(comm, cells, length)
    V = _compat.function_space(mesh, ("Lagrange", degree))
    u, v, w = fem.Function(V), ufl.TestFunction(V), ufl.TrialFunction(V)
    constant = lambda value: fem.Constant(mesh, PETSc.ScalarType(value))
    m_c, mu, eps_c = constant(m), constant(m**3 - m), constant(eps)
    u.x.array[:] = m
    x = ufl.SpatialCoordinate(mesh)[0]
    dx = ufl.dx(domain=mesh, metadata={"quadrature_degree": 2 * degree + 4})
    weight = 2 + ufl.cos(2 * math.pi * x / length) if weighted else 1.0
    residual = (eps_c**2 * ufl.inner(ufl.grad(u), ufl.grad(weight * v)) + (u**3 - u - mu) * weight * v) * dx
    constraint = (u - m_c) / length * dx
    functionals = {"a1": 2 / length * (u - m_c) * ufl.cos(math.pi * x / length) * dx,
                   "a2": 2 / length * (u - m_c) * ufl.cos(2 * math.pi * x / length) * dx,
                   "mean": u / length * dx}
    return BifurcationProblem(residual, u, {"m": m_c, "eps": eps_c}, scalars={"mu": mu}, constraints=[constraint],
                              functionals=functionals, mass=w * v * dx, inner_product=w * v / length * dx)


def cahn_hilliard_square(cells: int, eps: float, m: float, comm=MPI.COMM_WORLD) -> BifurcationProblem:
    """The same on the unit square (P1, crossed triangles: the mesh keeps the square's symmetry),
    where the first branch point has the double kernel cos(pi x), cos(pi y). Functionals a10 and
    a01: the coefficients of cos(pi x) and cos(pi y) in u - m."""
    mesh = _compat.rectangle_mesh(comm, (1.0, 1.0), (cells, cells))
    V = _compat.function_space(mesh, ("Lagrange", 1))
    u, v, w = fem.Function(V), ufl.TestFunction(V), ufl.TrialFunction(V)
    constant = lambda value: fem.Constant(mesh, PETSc.ScalarType(value))
    m_c, mu, eps_c = constant(m), constant(m**3 - m), constant(eps)
    u.x.array[:] = m
    x = ufl.SpatialCoordinate(mesh)
    dx = ufl.dx(domain=mesh, metadata={"quadrature_degree": 4})
    residual = (eps_c**2 * ufl.inner(ufl.grad(u), ufl.grad(v)) + (u**3 - u - mu) * v) * dx
    functionals = {"a10": 2 * (u - m_c) * ufl.cos(math.pi * x[0]) * dx, "a01": 2 * (u - m_c) * ufl.cos(math.pi * x[1]) * dx}
    return BifurcationProblem(residual, u, {"m": m_c}, scalars={"mu": mu}, constraints=[(u - m_c) * dx],
                              functionals=functionals, mass=w * v * dx, inner_product=w * v * dx)
