"""Differences between dolfinx versions, detected by feature, never by version string.

Tested with dolfinx 0.5.2 (Debian 12), 0.9.0 (Debian 13) and 0.11 (Debian unstable);
docs/compat.md tables what differs and how each difference is bridged. Everything else in the
project calls dolfinx through these functions where the releases spell a feature differently.
"""
from __future__ import annotations

import contextlib
import inspect
import signal
import threading
import types

import dolfinx.fem.petsc as _petsc
from dolfinx import fem

from bifurcation.jit import remember_loaded_modules

__all__ = ["petsc_vector", "function_space", "assemble", "create_matrix", "scatter_forward", "assemble_scalar",
           "apply_lifting", "set_bc", "compile_form", "interval_mesh", "rectangle_mesh", "gmsh_model_to_mesh",
           "interpolation_points", "expression", "xdmf_file", "output_function", "geometry_degree", "owned_size",
           "blocked_space", "cell_dofs", "gmsh_session"]

remember_loaded_modules()  # before the first form is compiled


def _keyword(function, new: str, old: str) -> str:
    """The name under which `function` takes an argument that was renamed from `old` to `new`."""
    return new if new in inspect.signature(function).parameters else old


# dolfinx 0.11's create_vector takes the function space(s) (its argument `V`), not the linear
# form (`L`) as up to 0.10.
_VECTOR_OF_SPACE = next(iter(inspect.signature(_petsc.create_vector).parameters)) != "L"


def _create_vector(form):
    """A ghosted PETSc Vec laid out as the linear form's test space."""
    return _petsc.create_vector(form.function_spaces[0] if _VECTOR_OF_SPACE else form)


# dolfinx 0.11 renamed assemble_matrix's `diagonal` to `diag`.
_DIAGONAL = _keyword(_petsc.assemble_matrix, "diag", "diagonal")


def _assemble_matrix(*matrix_and_form, bcs=(), diagonal: float = 1.0):
    """The bilinear form assembled into a new Mat, or into the Mat given first; returns the Mat.

    Rows and columns of Dirichlet dofs are zeroed, with `diagonal` on their diagonal.
    """
    return _petsc.assemble_matrix(*matrix_and_form, bcs=list(bcs), **{_DIAGONAL: diagonal})


# The dolfinx.fem.petsc functions called alike from 0.5 to 0.11: create_matrix and assemble_vector
# as they are (assemble_vector dispatches on an existing Vec), create_vector and assemble_matrix
# (dispatching on an existing Mat) through the bridges above. apply_lifting and set_bc are not
# among them (a keyword was renamed; use the functions below), so that a call through `assemble`
# works on all releases or fails on all.
assemble = types.SimpleNamespace(create_vector=_create_vector, create_matrix=_petsc.create_matrix,
                                 assemble_vector=_petsc.assemble_vector, assemble_matrix=_assemble_matrix)


# dolfinx 0.6 renamed fem.form's form_compiler_params/jit_params to form_compiler_options/
# jit_options, and 0.9 the scale of apply_lifting and set_bc to alpha.
_ALPHA = _keyword(_petsc.apply_lifting, "alpha", "scale")
_SET_BC_ALPHA = _keyword(_petsc.set_bc, "alpha", "scale")
_FORM_COMPILER_OPTIONS = _keyword(fem.form, "form_compiler_options", "form_compiler_params")
_JIT_OPTIONS = _keyword(fem.form, "jit_options", "jit_params")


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


def apply_lifting(b, forms, bcs, x0=(), alpha: float = 1.0) -> None:
    """b -= alpha A_j (g_j - x0_j) on the Dirichlet dofs of the bilinear forms `forms`."""
    _petsc.apply_lifting(b, forms, bcs=bcs, x0=list(x0), **{_ALPHA: alpha})


def set_bc(b, bcs, x0=None, alpha: float = 1.0) -> None:
    """b = alpha (g - x0) on the Dirichlet dofs (owned entries only)."""
    _petsc.set_bc(b, bcs, x0, **{_SET_BC_ALPHA: alpha})


# -- spatial problems: meshes, expressions, field output ------------------------------------
# The functions below are what the spatial half of the engine and the granular forms use; each
# bridges one feature whose spelling differs between dolfinx releases.

def compile_form(form, form_compiler_options: dict | None = None, jit_options: dict | None = None):
    """fem.form with the compiler and JIT options under the names this dolfinx uses."""
    return fem.form(form, **{_FORM_COMPILER_OPTIONS: form_compiler_options or {}, _JIT_OPTIONS: jit_options or {}})


def _equispaced_coordinates(mesh):
    """The mesh, its coordinate element given the Lagrange variant FFCx would give it; call at creation.

    FFCx 0.5 makes an unset variant of the coordinate element equispaced by mutating the shared
    ufl.Mesh, but only while it compiles something (a JIT cache miss). Forms hashed before the
    first miss of a process then hash differently from the same forms hashed after it (and UFL
    objects that were already keyed by the mesh see its hash change), so every run of a command
    recompiled some form (issue 7). Setting the variant here, before any form or function space
    exists, leaves FFCx nothing to change. UFL 2024 coordinate elements (basix.ufl) carry their
    variant and have no `variant()`; FFCx 0.9 leaves them alone.
    """
    import ufl

    domain = mesh.ufl_domain()
    element = domain.ufl_coordinate_element()
    if hasattr(element, "variant") and element.variant() is None:
        sub = element.sub_elements()[0]
        domain._ufl_coordinate_element = ufl.VectorElement(
            ufl.FiniteElement(sub.family(), sub.cell(), sub.degree(), sub.quadrature_scheme(), variant="equispaced"),
            dim=element.num_sub_elements())
    return mesh


@contextlib.contextmanager
def _signal_handlers_left_alone():
    """Off the main thread, signal.signal leaves the handler as it is instead of raising ValueError."""
    if threading.current_thread() is threading.main_thread():
        yield
        return
    original = signal.signal
    signal.signal = lambda number, handler: signal.getsignal(number)
    try:
        yield
    finally:
        signal.signal = original


@contextlib.contextmanager
def gmsh_session():
    """The gmsh module, initialised, and finalised on exit.

    gmsh sets SIGINT's handler (4.8 at its import and in finalize, later releases in initialize
    and finalize), which Python allows only on the main thread: elsewhere (a pytest-xdist worker
    whose tests run in a thread, an application's own threads) the import raised ValueError."""
    with _signal_handlers_left_alone():
        import gmsh

        gmsh.initialize()
        try:
            yield gmsh
        finally:
            gmsh.finalize()


def interval_mesh(comm, cells: int, length: float):
    from dolfinx import mesh

    return _equispaced_coordinates(mesh.create_interval(comm, cells, [0.0, float(length)]))


def rectangle_mesh(comm, lengths, cells, diagonal: str = "crossed"):
    """Triangles on [0, Lx] x [0, Ly]; `crossed` diagonals keep the mesh's reflection symmetries."""
    from dolfinx import mesh

    return _equispaced_coordinates(mesh.create_rectangle(
        comm, [[0.0, 0.0], [float(lengths[0]), float(lengths[1])]], [int(cells[0]), int(cells[1])],
        cell_type=mesh.CellType.triangle, diagonal=getattr(mesh.DiagonalType, diagonal)))


def gmsh_model_to_mesh(model, comm, rank: int, gdim: int):
    """(mesh, cell tags, facet tags) from a gmsh model that lives on `rank`.

    The module is dolfinx.io.gmshio up to dolfinx 0.9 and dolfinx.io.gmsh from 0.10 (gmshio, kept
    as an alias in 0.10, is gone in 0.11). model_to_mesh returns a tuple up to 0.9 and a MeshData
    named tuple from 0.10; both start with these three.
    """
    import importlib
    import importlib.util

    name = "dolfinx.io.gmsh" if importlib.util.find_spec("dolfinx.io.gmsh") else "dolfinx.io.gmshio"
    gmshio = importlib.import_module(name)
    mesh, cell_tags, facet_tags = gmshio.model_to_mesh(model, comm, rank, gdim=gdim)[:3]
    return _equispaced_coordinates(mesh), cell_tags, facet_tags


def interpolation_points(V):
    """Reference points at which V's element interpolates (a method up to dolfinx 0.9, a property from 0.10)."""
    points = V.element.interpolation_points
    return points() if callable(points) else points


def expression(ufl_expression, V):
    """A compiled expression that a Function of V can interpolate."""
    return fem.Expression(ufl_expression, interpolation_points(V))


def xdmf_file(comm, path, mode: str = "w"):
    from dolfinx.io import XDMFFile

    return XDMFFile(comm, str(path), mode)


def geometry_degree(mesh) -> int:
    """Polynomial degree of the mesh's coordinate element (1 for straight cells).

    The coordinate map's `degree` is the same in all releases; the UFL route is not (`degree()` is a
    method of UFL 2022 elements, a property of the basix.ufl elements of UFL 2024).
    """
    return int(_coordinate_map(mesh).degree)


def output_function(u):
    """u, or its interpolant into the Lagrange space of the mesh's degree, whichever XDMF accepts.

    dolfinx 0.5's XDMFFile.write_function writes any Function's values at the mesh's nodes; 0.9
    refuses a Function whose dof layout is not the mesh's (unless it is cell-wise constant).
    Interpolating here on both keeps the files the same. Scalar Lagrange or DG fields.
    """
    V = u.function_space
    mesh = V.mesh
    layout, nodes = V.dofmap.dof_layout, _coordinate_map(mesh).create_dof_layout()
    # Dofs on an entity counted from their list: ElementDofLayout.num_entity_dofs is gone in 0.11.
    same_layout = all(len(layout.entity_dofs(d, 0)) == len(nodes.entity_dofs(d, 0)) for d in range(mesh.topology.dim + 1))
    if layout.num_dofs == 1 or same_layout:
        return u
    out = fem.Function(function_space(mesh, ("Lagrange", geometry_degree(mesh))), name=u.name)
    out.interpolate(u)
    return out


def _coordinate_map(mesh):
    """The mesh's (single) coordinate map: `geometry.cmaps[0]` where there is a list (deprecating
    `geometry.cmap` in 0.11), else `geometry.cmap`."""
    geometry = mesh.geometry
    return geometry.cmaps[0] if hasattr(geometry, "cmaps") else geometry.cmap


def owned_size(V) -> int:
    """Number of dofs this rank owns in V (scalar spaces)."""
    return V.dofmap.index_map.size_local * V.dofmap.index_map_bs


def blocked_space(V, components: int):
    """The space of `components`-vectors whose every component is in V's (scalar) element.

    UFL 2022's VectorElement wraps an existing element (dolfinx 0.5); basix.ufl.blocked_element
    does from dolfinx 0.7 on, where elements are basix.ufl's.
    """
    element = V.ufl_element()
    if hasattr(fem, "functionspace"):
        import basix.ufl

        return fem.functionspace(V.mesh, basix.ufl.blocked_element(element, shape=(components,)))
    import ufl

    return fem.FunctionSpace(V.mesh, ufl.VectorElement(element, dim=components))


def cell_dofs(V):
    """V's dof map as one flat array of cell dofs (an AdjacencyList up to dolfinx 0.6, a 2D array after)."""
    import numpy as np

    cells = V.dofmap.list
    return np.asarray(getattr(cells, "array", cells)).ravel()
