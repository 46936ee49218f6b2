"""Differences between dolfinx versions, detected by feature, never by version string.

Written against dolfinx 0.5.2 (Debian 12); later spellings are used where they exist.
"""
from __future__ import annotations

from dolfinx import fem

__all__ = ["petsc_vector", "function_space", "assemble", "create_matrix", "scatter_forward", "assemble_scalar"]

import dolfinx.fem.petsc as assemble  # assemble_vector, assemble_matrix, apply_lifting, set_bc


def petsc_vector(function: fem.Function):
    """The PETSc Vec that holds a Function's degrees of freedom (owned + ghosts)."""
    x = function.x
    if hasattr(x, "petsc_vec"):  # dolfinx >= 0.8
        return x.petsc_vec
    return function.vector


def function_space(mesh, element):
    """fem.functionspace (dolfinx >= 0.7) or fem.FunctionSpace (older)."""
    if hasattr(fem, "functionspace"):
        return fem.functionspace(mesh, element)
    return fem.FunctionSpace(mesh, element)


def create_matrix(form):
    return assemble.create_matrix(form)


def scatter_forward(function: fem.Function) -> None:
    function.x.scatter_forward()


def assemble_scalar(form) -> float:
    """The local (this rank's) contribution to a rank-0 form."""
    return fem.assemble_scalar(form)
