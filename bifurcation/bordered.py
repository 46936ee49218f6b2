"""Bordered matrices assembled whole, for direct solvers that pivot.

    M = [ J    B ]     J: n x n field matrix (distributed AIJ, as dolfinx assembles it)
        [ C^T  D ]     B: n x k border columns, C^T: k x n border rows, D: k x k

Block elimination with a factorisation of J alone loses accuracy where J is singular and M is
not (at the bulk spinodal of a spatial homogeneous branch, at branch points). Assembled whole,
M is factorised by MUMPS with pivoting, which handles that case like any other: the dense
border rows and columns are ordered last by its fill-reducing ordering, so they add O(n k) fill.

Layout: field rows and columns keep their global numbers 0..n-1; the k border unknowns are
n..n+k-1, owned by the last rank. A vector of M is [this rank's owned field dofs | the k border
values on the last rank]. M is a MatNest of the four blocks converted to AIJ. Under MPI the
conversion goes into a staging matrix whose values are then copied into M (same pattern): a
conversion into M itself marks its pattern as new there, and the LU would redo its symbolic
factorisation (MUMPS's analysis) at every update (measured on 2 ranks); in serial it does not,
and M is converted into directly. The border rows are set
as the columns of C (n x k, like B) and transposed: inserting k dense rows of length n entry by
entry costs more than assembling J (measured, 1e5 dofs).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
from petsc4py import PETSc

__all__ = ["BorderedLayout", "BorderedMatrix"]


class BorderedLayout:
    """Vectors of M's layout (see the module's doc), taken apart into a field Vec and the border
    (the same on every rank) and put together again. What a solver on M needs without M itself."""

    def __init__(self, J: PETSc.Mat, k: int):
        self.comm = J.getComm()
        self._mpi = self.comm.tompi4py()
        self.k = k
        self.n_local, self.n = J.getLocalSize()[0], J.getSize()[0]
        self.start = J.getOwnershipRange()[0]
        self.border_owner = self.comm.size - 1
        self.k_local = k if self.comm.rank == self.border_owner else 0

    def sizes(self) -> tuple[int, int]:
        """(local, global) size of a vector of M."""
        return (self.n_local + self.k_local, self.n + self.k)

    def vector(self) -> PETSc.Vec:
        """A vector of M's layout (zero)."""
        vec = PETSc.Vec().createMPI(self.sizes(), comm=self.comm)
        vec.set(0.0)
        return vec

    def join(self, field: PETSc.Vec | None, border: Sequence[float], out: PETSc.Vec) -> PETSc.Vec:
        """out = [field's owned dofs | border] (border given on every rank)."""
        array = out.getArray()
        if field is None:
            array[: self.n_local] = 0.0
        else:
            array[: self.n_local] = field.getArray(readonly=True)[: self.n_local]
        if self.k_local:
            array[self.n_local:] = np.asarray(border, dtype=float)
        return out

    def unpack(self, vec: PETSc.Vec, field: PETSc.Vec | None = None) -> np.ndarray:
        """Copy the field part into `field`'s owned entries and return the border, the same on every
        rank (one broadcast; no ghost update, for the products of a Krylov solve)."""
        array = vec.getArray(readonly=True)
        if field is not None:
            field.getArray()[: self.n_local] = array[: self.n_local]
        border = np.array(array[self.n_local:], dtype=float) if self.k_local else np.empty(self.k)
        if self.comm.size > 1:
            self._mpi.Bcast(border, root=self.border_owner)
        return border

    def split(self, vec: PETSc.Vec, field: PETSc.Vec | None = None) -> np.ndarray:
        """`unpack` into a ghosted field vector, as the engine's states are, its ghosts updated."""
        border = self.unpack(vec, field)
        if field is not None:
            field.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        return border


class BorderedMatrix(BorderedLayout):
    """[[J, B], [C^T, D]] with k borders, as one AIJ matrix (`self.mat`), updated in place."""

    def __init__(self, J: PETSc.Mat, k: int):
        super().__init__(J, k)
        n_local, k_local = self.n_local, self.k_local
        self.B, self.C_columns = (PETSc.Mat().createAIJ(((n_local, self.n), (k_local, k)), nnz=(k_local, k - k_local),
                                                        comm=self.comm) for _ in range(2))
        self.D = PETSc.Mat().createAIJ(((k_local, k), (k_local, k)), nnz=(k_local, 0), comm=self.comm)
        for block in (self.B, self.C_columns, self.D):
            block.setUp()
        self.C = PETSc.Mat()
        self.mat: PETSc.Mat | None = None
        self._nest, self._J = None, None
        self._staging = PETSc.Mat()
        self._owned = np.arange(self.start, self.start + n_local, dtype=PETSc.IntType)

    def update(self, J: PETSc.Mat, cols: Sequence[PETSc.Vec] = (), rows: Sequence[PETSc.Vec] = (),
               D: np.ndarray | None = None) -> PETSc.Mat:
        """Set the blocks (missing borders are zero) and return the assembled M."""
        k, owned = self.k, self._owned
        values = np.zeros((self.n_local, k))
        for j, col in enumerate(cols):
            values[:, j] = col.getArray(readonly=True)[: self.n_local]
        self.B.setValues(owned, np.arange(k, dtype=PETSc.IntType), values)
        self.B.assemble()
        values = np.zeros((self.n_local, k))
        for i, row in enumerate(rows):
            values[:, i] = row.getArray(readonly=True)[: self.n_local]
        self.C_columns.setValues(owned, np.arange(k, dtype=PETSc.IntType), values)
        self.C_columns.assemble()
        self.C_columns.transpose(out=self.C)
        if self.k_local:
            block = np.zeros((k, k)) if D is None else np.asarray(D, dtype=float).reshape(k, k)
            self.D.setValues(np.arange(k, dtype=PETSc.IntType), np.arange(k, dtype=PETSc.IntType), block)
        self.D.assemble()
        if self._J is not J:  # the nest holds references to the blocks, their values are read at conversion
            if self._nest is not None:
                self._nest.destroy()
            self._nest, self._J = PETSc.Mat().createNest([[J, self.B], [self.C, self.D]], comm=self.comm), J
        # petsc4py converts in place without `out`: the target would be the nest itself
        if self.comm.size == 1:  # a serial conversion keeps M's pattern: no staging copy (2-4 ms at 1e5 dofs)
            if self.mat is None:
                self.mat = PETSc.Mat()
            self._nest.convert("aij", out=self.mat)
            return self.mat
        self._nest.convert("aij", out=self._staging)
        if self.mat is None:
            self.mat = self._staging.duplicate(copy=True)
        else:
            self._staging.copy(self.mat, structure=PETSc.Mat.Structure.SAME_NONZERO_PATTERN)
        return self.mat

    def destroy(self) -> None:
        for block in (self._nest, self.B, self.C_columns, self.C, self.D, self._staging, self.mat):
            if block is not None:
                block.destroy()
