"""Benchmark: remedies for bordered solves where the field block J is singular and the bordered system is not.

The system is the continuation's: [J F_s F_p; G_u^T G_s G_p; row] on Neumann Bratu with a
mean constraint (studies/neumann_bratu.py), at lambda = 0 where J is exactly singular (the
Neumann stiffness) and at lambda = 1 where J is regular; a random arclength row and random
right-hand side. Remedies:

* block elimination on a factorisation of J (the engine's solver for J: PETSc's LU with RCM
  ordering in serial 1D, MUMPS otherwise), with 0, 1 and 3 steps of iterative refinement on the
  whole bordered system, and refinement to convergence (until a correction is below 1e-13 of
  the solution or no longer halves, at most 10 steps);
* the whole bordered matrix (`BorderedMatrix`) factorised by MUMPS, and in serial by KLU
  (SuiteSparse, partial pivoting) and by PETSc's own LU (no pivoting; nested-dissection ordering).

Printed per case and remedy: the relative error against a dense numpy solve of the same
assembled matrix (up to 3000 unknowns) or else the relative residual of the whole bordered
system, milliseconds per factorisation (numeric only: the pattern's symbolic work is done once
beforehand, as along a branch; for block elimination it includes the k solves J^{-1} B) and
milliseconds per solve.
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

from bifurcation import io
from bifurcation.bordered import BorderedMatrix
from bifurcation.newton import LinearSystem
from studies.neumann_bratu import neumann_bratu_problem

DENSE_REFERENCE = 3000  # unknowns up to which the error is measured against a dense solve


class Bordered:
    """The assembled pieces of one bordered system: J, border columns, border rows (scaled), D."""

    def __init__(self, system: LinearSystem, seed: int = 1):
        comm = system.problem.comm
        rng = np.random.default_rng(seed + comm.rank)
        self.system, self.comm = system, comm
        self.J = system.A
        self.n_local = system.b.getLocalSize()
        m = system.m
        self.row = system.zero_state()  # the arclength row, as the engine takes it
        self.row.u.getArray()[: self.n_local] = rng.standard_normal(self.n_local)
        self.row.s, self.row.p = comm.bcast(rng.standard_normal(m)), float(comm.bcast(rng.standard_normal()))
        row_u = self.row.u.copy()
        row_u.scale(system.weight)
        self.cols = list(system.cols)
        self.rows = [*system.G_u, row_u]
        self.D = np.vstack([system.D, np.append(self.row.s, self.row.p)])
        self.k = m + 1
        self.f = system.b.duplicate()
        self.f.getArray()[: self.n_local] = rng.standard_normal(self.n_local)
        self.g = comm.bcast(rng.standard_normal(self.k))

    def residual(self, x: PETSc.Vec, y: np.ndarray, f: PETSc.Vec, g: np.ndarray):
        """(f - J x - B y, g - C^T x - D y)."""
        r = f.copy()
        Jx = f.duplicate()
        self.J.mult(x, Jx)
        r.axpy(-1.0, Jx)
        Jx.destroy()
        for j, col in enumerate(self.cols):
            r.axpy(-y[j], col)
        r_g = np.array([g[i] - row.dot(x) - self.D[i] @ y for i, row in enumerate(self.rows)])
        return r, r_g

    def relative_residual(self, x, y) -> float:
        r, r_g = self.residual(x, y, self.f, self.g)
        value = np.sqrt(r.norm() ** 2 + r_g @ r_g) / np.sqrt(self.f.norm() ** 2 + self.g @ self.g)
        r.destroy()
        return float(value)

    def dense(self) -> tuple[np.ndarray, np.ndarray]:
        """The whole matrix and right-hand side as dense arrays on every rank (global numbering)."""
        n, k = self.J.getSize()[0], self.k
        start = self.J.getOwnershipRange()[0]
        indptr, indices, values = self.J.getValuesCSR()
        local = lambda vec: vec.getArray(readonly=True)[: self.n_local].copy()
        pieces = self.comm.allgather((start, indptr, indices, values, [local(c) for c in self.cols],
                                      [local(r) for r in self.rows], local(self.f)))
        M = np.zeros((n + k, n + k))
        rhs = np.zeros(n + k)
        for start, indptr, indices, values, cols, rows, f in pieces:
            for i in range(len(indptr) - 1):
                M[start + i, indices[indptr[i]:indptr[i + 1]]] = values[indptr[i]:indptr[i + 1]]
            stop = start + len(f)
            for j, col in enumerate(cols):
                M[start:stop, n + j] = col
            for i, row in enumerate(rows):
                M[n + i, start:stop] = row
            rhs[start:stop] = f
        M[n:, n:] = self.D
        rhs[n:] = self.g
        return M, rhs

    def gather(self, x: PETSc.Vec, y: np.ndarray) -> np.ndarray:
        return np.concatenate([*self.comm.allgather(x.getArray(readonly=True)[: self.n_local]), y])


class BlockElimination:
    """x = J^{-1}(f - B y), S y = g - C^T J^{-1} f, S = D - C^T J^{-1} B; `refine` steps, or to convergence."""

    def __init__(self, system: Bordered, refine: int | None, tolerance: float = 1e-13, cap: int = 10):
        self.s, self.refine, self.tolerance, self.cap = system, refine, tolerance, cap
        # the engine's solver for J before the whole matrix: a band LU in serial 1D, MUMPS otherwise
        self.ksp = PETSc.KSP().create(system.comm)
        self.ksp.setType("preonly")
        pc = self.ksp.getPC()
        pc.setType("lu")
        tdim = system.system.problem.u.function_space.mesh.topology.dim
        if system.comm.size == 1 and tdim == 1:
            pc.setFactorSolverType("petsc")
            pc.setFactorOrdering("rcm")
            pc.setFactorPivot(zeropivot=0.0)  # J is singular: only an exact zero pivot is an error
        else:
            pc.setFactorSolverType("mumps")
        self.steps = 0

    def _J(self, rhs):
        out = rhs.duplicate()
        self.ksp.solve(rhs, out)
        if self.ksp.getConvergedReason() < 0:
            raise np.linalg.LinAlgError(f"J solve failed (KSP reason {self.ksp.getConvergedReason()})")
        return out

    def factor(self) -> None:
        self.s.J.assemble()  # a new state: PETSc refactorises only a matrix that changed
        self.ksp.setOperators(self.s.J)
        self.ksp.setUp()
        self.Z = [self._J(col) for col in self.s.cols]
        self.S = self.s.D - np.array([[row.dot(z) for z in self.Z] for row in self.s.rows])

    def _eliminate(self, f, g):
        x = self._J(f)
        y = np.linalg.solve(self.S, g - np.array([row.dot(x) for row in self.s.rows]))
        for j, z in enumerate(self.Z):
            x.axpy(-y[j], z)
        return x, y

    def solve(self, f, g):
        x, y = self._eliminate(f, g)
        self.steps, previous = 0, np.inf
        for _ in range(self.refine if self.refine is not None else self.cap):
            r, r_g = self.s.residual(x, y, f, g)
            dx, dy = self._eliminate(r, r_g)
            x.axpy(1.0, dx)
            y = y + dy
            self.steps += 1
            size = np.sqrt(dx.norm() ** 2 + dy @ dy)
            r.destroy()
            dx.destroy()
            # converged, or stalled at the round-off of the residual
            if self.refine is None and (size <= self.tolerance * np.sqrt(x.norm() ** 2 + y @ y) or size > 0.5 * previous):
                break
            previous = size
        return x, y


class WholeMatrix:
    """The bordered matrix assembled as one AIJ and factorised by `solver` (LU)."""

    def __init__(self, system: Bordered, solver: str, ordering: str | None = None):
        self.s = system
        self.matrix = BorderedMatrix(system.J, system.k)
        self.ksp = PETSc.KSP().create(system.comm)
        self.ksp.setType("preonly")
        pc = self.ksp.getPC()
        pc.setType("lu")
        pc.setFactorSolverType(solver)
        if ordering:
            pc.setFactorOrdering(ordering)
        self.rhs = self.out = None

    def factor(self) -> None:
        M = self.matrix.update(self.s.J, self.s.cols, self.s.rows, self.s.D)
        self.ksp.setOperators(M)
        self.ksp.setUp()
        if self.rhs is None:
            self.rhs, self.out = self.matrix.vector(), self.matrix.vector()

    def solve(self, f, g):
        self.matrix.join(f, g, self.rhs)
        self.ksp.solve(self.rhs, self.out)
        if self.ksp.getConvergedReason() < 0:
            raise np.linalg.LinAlgError(f"bordered solve failed (KSP reason {self.ksp.getConvergedReason()})")
        x = f.duplicate()
        y = self.matrix.split(self.out, x)
        return x, y


def remedies(comm) -> dict:
    out = {f"block elimination, {r} refinement step(s)": (lambda s, r=r: BlockElimination(s, r)) for r in (0, 1, 3)}
    out["block elimination, refined to 1e-13 (cap 10)"] = lambda s: BlockElimination(s, None)
    if PETSc.Sys.hasExternalPackage("mumps"):
        out["whole bordered matrix, MUMPS"] = lambda s: WholeMatrix(s, "mumps")
    if comm.size == 1:
        if PETSc.Sys.hasExternalPackage("suitesparse"):
            out["whole bordered matrix, KLU"] = lambda s: WholeMatrix(s, "klu")
        out["whole bordered matrix, PETSc LU (nd)"] = lambda s: WholeMatrix(s, "petsc", "nd")
    return out


def _timed(call, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        started = time.perf_counter()
        call()
        best = min(best, time.perf_counter() - started)
    return MPI.COMM_WORLD.allreduce(best, op=MPI.MAX)


def measure(cells: int, dim: int = 1, degree: int = 1, lam: float = 0.0, repeats: int = 3, comm=MPI.COMM_WORLD,
            only=None) -> dict:
    """{remedy: {"error" or "residual", "ms_factor", "ms_solve", ...}} for one problem."""
    problem = neumann_bratu_problem(cells, dim, degree, comm, lam=lam)
    system = LinearSystem(problem, "lambda")
    system.residual()
    system.jacobian()
    s = Bordered(system)
    size = s.J.getSize()[0] + s.k
    reference = None
    if size <= DENSE_REFERENCE:
        M, rhs = s.dense()
        reference = np.linalg.solve(M, rhs)
        condition = float(np.linalg.cond(M))
    results = {"unknowns": size, "condition": condition if reference is not None else None}
    for name, build in remedies(comm).items():
        if only is not None and name not in only:
            continue
        remedy = build(s)
        entry = {}
        try:
            remedy.factor()  # symbolic and first numeric factorisation
            entry["ms_factor"] = 1e3 * _timed(remedy.factor, repeats)
            x, y = remedy.solve(s.f, s.g)
            entry["ms_solve"] = 1e3 * _timed(lambda: remedy.solve(s.f, s.g)[0].destroy(), repeats)
            if reference is not None:
                entry["error"] = float(np.linalg.norm(s.gather(x, y) - reference) / np.linalg.norm(reference))
            entry["residual"] = s.relative_residual(x, y)
            if isinstance(remedy, BlockElimination) and remedy.refine is None:
                entry["steps"] = remedy.steps
        except (np.linalg.LinAlgError, PETSc.Error) as error:
            entry["failed"] = str(error).splitlines()[0]
        results[name] = entry
    return results


def _line(name: str, entry: dict) -> str:
    if "failed" in entry:
        return f"    {name:46s} failed: {entry['failed']}"
    accuracy = f"error {entry['error']:8.1e}" if "error" in entry else f"resid {entry['residual']:8.1e}"
    steps = f" ({entry['steps']} steps)" if "steps" in entry else ""
    return f"    {name:46s} {accuracy}   {entry['ms_factor']:9.2f} ms/factor {entry['ms_solve']:9.3f} ms/solve{steps}"


def mumps_controls(cells: int = 400, length: float = 100.0, fillings=(0.6, 0.85), repeats: int = 2) -> dict:
    """MUMPS's ordering ICNTL(7) (0 AMD, 6 QAMD, 7 MUMPS's automatic choice) and pivot threshold
    CNTL(1) (0.01, 0.5) on the granular continuation system of a 2D P1 rectangle (`cells` along
    the length, about 0.6 cells^2 dofs) at homogeneous states: {(f, icntl_7, cntl_1): {"s_first"
    (analysis and first factorisation), "ms_factor" (numeric, best of repeats), "ms_solve",
    "residual"}}. Each configuration is a `DirectSolver` under its own prefix, the controls given
    as options under it (the route a user takes), removed afterwards."""
    from bifurcation.linear_solvers import DirectSolver
    from forms.parameters import preset
    from forms.spatial import Domain, spatial_model

    options = PETSc.Options()
    results = {}
    for f in fillings:
        model = spatial_model(preset("fig3"), Domain(2, "rectangle", length, None, cells, 1), f)
        system = LinearSystem(model.problem, "f")
        system.residual()
        system.jacobian()
        s = Bordered(system)
        for icntl_7 in (0, 6, 7):
            for cntl_1 in (0.01, 0.5):
                prefix = f"bench_mumps_{icntl_7}_{int(100 * cntl_1)}_"
                chosen = {f"{prefix}mat_mumps_icntl_7": icntl_7, f"{prefix}mat_mumps_cntl_1": cntl_1}
                for name, value in chosen.items():
                    options[name] = value
                solver = DirectSolver(s.J, s.k, prefix, 2, {"factor": 0, "solve": 0}, {"factor": 0.0, "solve": 0.0})
                first = _timed(lambda: solver.factor(s.cols, s.rows, s.D), 1)
                factor = _timed(lambda: solver.factor(s.cols, s.rows, s.D), repeats)
                x, y = solver.solve(s.f, s.g)
                solve = _timed(lambda: solver.solve(s.f, s.g)[0].destroy(), repeats)
                results[(f, icntl_7, cntl_1)] = {"unknowns": s.J.getSize()[0] + s.k, "s_first": first,
                                                 "ms_factor": 1e3 * factor, "ms_solve": 1e3 * solve,
                                                 "residual": s.relative_residual(x, y)}
                x.destroy()
                solver.destroy()
                for name in chosen:
                    options.delValue(name)
        system.destroy()
    return results


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cells", type=int, nargs="*", default=[1000, 10000] if os.environ.get("CI") else [1000, 10000, 100000])
    parser.add_argument("--no-2d", action="store_true", help="skip the 2D case (a 150 x 150 square)")
    parser.add_argument("--mumps", type=int, metavar="CELLS", default=None,
                        help="instead: MUMPS's ordering and pivot threshold on the granular 2D P1 rectangle "
                             "with CELLS cells along its length (400: about 1e5 unknowns)")
    args = parser.parse_args(argv)
    if args.mumps is not None:
        results = mumps_controls(args.mumps)
        if io.is_root():
            for (f, icntl_7, cntl_1), entry in results.items():
                print(f"f = {f}, {entry['unknowns']} unknowns, ICNTL(7) = {icntl_7}, CNTL(1) = {cntl_1:4}: "
                      f"first {entry['s_first']:6.2f} s, {entry['ms_factor']:8.1f} ms/factor, "
                      f"{entry['ms_solve']:6.1f} ms/solve, residual {entry['residual']:.1e}")
        return results
    cases = [(f"1D P1, {cells} cells", cells, 1, 1) for cells in args.cells]
    cases.append((f"1D P2, {args.cells[0]} cells", args.cells[0], 1, 2))
    if not args.no_2d:
        cases.append(("2D P1, 150 x 150", 150, 2, 1))
    results = {}
    root = io.is_root()
    for label, cells, dim, degree in cases:
        for lam, kind in ((0.0, "J singular"), (1.0, "J regular")):
            entry = measure(cells, dim, degree, lam)
            results[f"{label}, {kind}"] = entry
            if root:
                condition = f", bordered condition {entry['condition']:.1e}" if entry["condition"] else ""
                print(f"{label}, {kind} ({entry['unknowns']} unknowns, {MPI.COMM_WORLD.size} rank(s){condition}):")
                for name, value in entry.items():
                    if isinstance(value, dict):
                        print(_line(name, value))
    return results


if __name__ == "__main__":
    main()
