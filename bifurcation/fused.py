"""The rank-1 and rank-0 forms of a Newton iteration assembled in one pass.

F, dF/ds_k, dF/dp and dG_j/du of a nonlinear model evaluate the same closures at the same
quadrature points. Assembled one by one, each kernel evaluates them again. Here they are the
components of one form on the blocked space V^n. FFCx compiles that form into one kernel,
which evaluates each shared subexpression once per quadrature point. On the granular model
at 108,481 P1 unknowns, the seven forms of an iteration take 247 ms one by one and 119 ms
fused (`studies.bench_assembly`).

The scalars (the constraints G_j and their derivatives in s and p) join as components too.
If the basis of V is a partition of unity (sum_i phi_i = 1, as for Lagrange elements), the
integral of g is the sum over the dofs of the assembled vector of g v. Each component is the
same integral as its own form, on the same quadrature rule. The fused pass is therefore used
only where that holds exactly (`FusedForms` raises `NotFusable` otherwise):

* u is a scalar field whose basis is a partition of unity;
* every integral is over cells or exterior facets and names its quadrature degree, so that
  multiplying by a test function does not change the rule UFL would estimate;
* the blocked space numbers its dofs as V does, rank by rank.
"""
from __future__ import annotations

import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI
from petsc4py import PETSc
from ufl.algorithms.map_integrands import map_integrands

from bifurcation import _compat
from bifurcation.errors import InputError
from bifurcation.problem import BifurcationProblem, _compiled

__all__ = ["FusedForms", "NotFusable"]

_INTEGRAL_TYPES = ("cell", "exterior_facet")


class _Layout:
    """Where each piece of a Newton iteration sits among the fused form's components, for m
    scalars: F; the border columns dF/ds_1 .. dF/ds_m, dF/dp; the constraint rows dG_1/du ..
    dG_m/du; then the scalars G_1 .. G_m, dG_j/ds_k (row-major) and dG_j/dp. The forms are built
    (`_linearisation`) and read back (`FusedForms`) from these indices alone."""

    def __init__(self, m: int):
        self.residual = 0
        self.columns = range(1, m + 2)  # the last one dF/dp
        self.rows = range(m + 2, 2 * m + 2)
        self.G = range(2 * m + 2, 3 * m + 2)
        self.G_s = range(3 * m + 2, 3 * m + 2 + m * m)
        self.G_p = range(3 * m + 2 + m * m, 4 * m + 2 + m * m)
        self.vectors = 2 * m + 2  # the components below are vectors (test function v), the rest scalars
        self.size = 4 * m + 2 + m * m


def _linearisation(problem: BifurcationProblem, parameter: str) -> list:
    """The UFL forms of one Newton iteration, in the order of `_Layout`."""
    m = problem.n_scalars
    form, layout = problem.linearisation, _Layout(m)
    pieces = {layout.residual: ("F",), layout.columns[m]: ("F_p", parameter)}
    pieces.update({layout.columns[k]: ("F_s", k) for k in range(m)})
    pieces.update({layout.rows[j]: ("G_u", j) for j in range(m)})
    pieces.update({layout.G[j]: ("G", j) for j in range(m)})
    pieces.update({layout.G_s[j * m + k]: ("G_s", j, k) for j in range(m) for k in range(m)})
    pieces.update({layout.G_p[j]: ("G_p", parameter, j) for j in range(m)})
    return [form(pieces[i]) for i in range(layout.size)]


class NotFusable(InputError):
    """The problem's forms cannot be fused exactly; the message says why."""


def _check_fusable(problem: BifurcationProblem, forms) -> None:
    V = problem.u.function_space
    if problem.u.ufl_shape != () or V.dofmap.index_map_bs != 1:
        raise NotFusable("the field is not scalar")
    for form in forms:
        for integral in form.integrals():
            if integral.integral_type() not in _INTEGRAL_TYPES:
                raise NotFusable(f"a form has a {integral.integral_type()} integral (only cell and exterior facet ones fuse)")
            if "quadrature_degree" not in integral.metadata():
                raise NotFusable("a form does not name its quadrature degree (dx(metadata={'quadrature_degree': q}))")
    one = fem.Function(V)
    one.interpolate(lambda x: np.ones(x.shape[1]))
    if not problem.comm.allreduce(bool(np.allclose(one.x.array, 1.0, rtol=0.0, atol=1e-14)), op=MPI.LAND):
        raise NotFusable("the basis of the field's space is not a partition of unity")


def _same_numbering(V, W, comm) -> bool:
    local = (np.array_equal(_compat.cell_dofs(W), _compat.cell_dofs(V))
             and W.dofmap.index_map.size_local == V.dofmap.index_map.size_local
             and np.array_equal(W.dofmap.index_map.ghosts, V.dofmap.index_map.ghosts))
    return comm.allreduce(local, op=MPI.LAND)


class FusedForms:
    """One compiled form on V^n whose components are the Newton iteration's vectors and scalars.

    `assemble()` at the loaded state; then `copy_residual`, `copy_column` and `copy_row` put F,
    the border column k ([dF/ds_1 .. dF/ds_m, dF/dp]) and the constraint row j (dG_j/du) into a
    field Vec, and `G` and `D` ([dG/ds | dG/dp]) hold the scalars, global on every rank.
    `current()` tells whether the loaded state is still the one assembled at: every coefficient
    (the field among them) and every constant of the forms, on every rank. `passes` counts the
    assemblies.
    """

    def __init__(self, problem: BifurcationProblem, parameter: str):
        """Raises `NotFusable` where the fused forms would not be exact."""
        self.problem, self.m = problem, problem.n_scalars
        key = ("fused", parameter)
        if key not in problem._cache:  # the space with the form compiled on it, once per problem and parameter
            problem._cache[key] = _fused_form(problem, parameter)
        self.form, self.components, ufl_form = problem._cache[key]
        self._coefficients, self._constants = ufl_form.coefficients(), ufl_form.constants()
        self.vector = _compat.assemble.create_vector(self.form)
        self._owned = problem.u.function_space.dofmap.index_map.size_local
        self._layout = _Layout(self.m)
        self.G, self.D = np.zeros(self.m), np.zeros((self.m, self.m + 1))
        self._state: list | None = None
        self.passes = 0

    def _loaded_state(self) -> list:
        return [*(f.x.array.copy() for f in self._coefficients), *(np.array(c.value) for c in self._constants)]

    def current(self) -> bool:
        local = self._state is not None and all(np.array_equal(a, b) for a, b in zip(self._state, self._loaded_state()))
        return self.problem.comm.allreduce(local, op=MPI.LAND)

    def assemble(self) -> None:
        m = self.m
        with self.vector.localForm() as local:
            local.set(0.0)
        _compat.assemble.assemble_vector(self.vector, self.form)
        self.vector.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        layout = self._layout
        owned = self.vector.getArray(readonly=True).reshape(-1, self.components)
        values = np.zeros(layout.size)  # indexed as the components; only the scalars' are summed
        values[layout.vectors:] = self.problem.comm.allreduce(owned[:, layout.vectors:].sum(axis=0), op=MPI.SUM)
        self.G = values[layout.G]
        self.D = np.hstack([values[layout.G_s].reshape(m, m), values[layout.G_p].reshape(m, 1)])
        self._state = self._loaded_state()
        self.passes += 1

    def copy_residual(self, out: PETSc.Vec) -> None:
        self._copy(self._layout.residual, out)

    def copy_column(self, k: int, out: PETSc.Vec) -> None:
        self._copy(self._layout.columns[k], out)

    def copy_row(self, j: int, out: PETSc.Vec) -> None:
        self._copy(self._layout.rows[j], out)

    def _copy(self, i: int, out: PETSc.Vec) -> None:
        """Component i's owned entries into out, its ghost entries zero: a caller that adds into the
        local form and sums the ghosts into their owners again (the residual's lifting) would
        otherwise count the shared dofs twice."""
        owned = self.vector.getArray(readonly=True).reshape(-1, self.components)
        with out.localForm() as local:
            array = local.array
            array[: self._owned] = owned[:, i]
            array[self._owned:] = 0.0

    def destroy(self) -> None:
        self.vector.destroy()


def _fused_form(problem: BifurcationProblem, parameter: str):
    """(compiled form, number of components, its UFL form) on a blocked space built for it."""
    components = _linearisation(problem, parameter)
    vectors = _Layout(problem.n_scalars).vectors
    _check_fusable(problem, components)
    V = problem.u.function_space
    W = _compat.blocked_space(V, len(components))
    if not _same_numbering(V, W, problem.comm):
        raise NotFusable("the blocked space numbers its dofs differently from the field's")
    w = ufl.TestFunction(W)
    fused = None
    for i, form in enumerate(components):
        if form.empty():
            continue
        if i < vectors:
            piece = ufl.replace(form, {form.arguments()[0]: w[i]})
        else:
            piece = map_integrands(lambda integrand, i=i: integrand * w[i], form)
        fused = piece if fused is None else fused + piece
    return _compiled(fused, problem.compile_options), len(components), fused
