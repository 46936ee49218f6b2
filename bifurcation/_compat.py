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


# -- spatial problems: meshes, expressions, field output ------------------------------------
# The functions below are what the spatial half of the engine and the granular forms use; each
# bridges one feature whose spelling differs between dolfinx releases.

def compile_form(form, form_compiler_options: dict | None = None, jit_options: dict | None = None):
    """fem.form with the compiler and JIT options under the names this dolfinx uses."""
    return fem.form(form, form_compiler_params=form_compiler_options or {}, jit_params=jit_options or {})


def interval_mesh(comm, cells: int, length: float):
    from dolfinx import mesh

    return mesh.create_interval(comm, cells, [0.0, float(length)])


def rectangle_mesh(comm, lengths, cells, diagonal: str = "crossed"):
    """Triangles on [0, Lx] x [0, Ly]; `crossed` diagonals keep the mesh's reflection symmetries."""
    from dolfinx import mesh

    return mesh.create_rectangle(comm, [[0.0, 0.0], [float(lengths[0]), float(lengths[1])]], [int(cells[0]), int(cells[1])],
                                 cell_type=mesh.CellType.triangle, diagonal=getattr(mesh.DiagonalType, diagonal))


def gmsh_model_to_mesh(model, comm, rank: int, gdim: int):
    """(mesh, cell tags, facet tags) from a gmsh model that lives on `rank`."""
    from dolfinx.io import gmshio

    mesh, cell_tags, facet_tags = gmshio.model_to_mesh(model, comm, rank, gdim=gdim)[:3]
    return mesh, cell_tags, facet_tags


def interpolation_points(V):
    points = V.element.interpolation_points
    return points() if callable(points) else points


def expression(ufl_expression, V):
    """A compiled expression that a Function of V can interpolate."""
    return fem.Expression(ufl_expression, interpolation_points(V))


def xdmf_file(comm, path, mode: str = "w"):
    from dolfinx.io import XDMFFile

    return XDMFFile(comm, str(path), mode)


def geometry_degree(mesh) -> int:
    """Polynomial degree of the mesh's coordinate element (1 for straight cells)."""
    element = mesh.ufl_domain().ufl_coordinate_element()
    return int(element.degree())


def owned_size(V) -> int:
    """Number of dofs this rank owns in V (scalar spaces)."""
    return V.dofmap.index_map.size_local * V.dofmap.index_map_bs
