"""Bordered Newton corrector: the field Jacobian factorised once per iterate, borders by block elimination.

The extended systems of continuation have the form

    [ J    B ] [du]   [f]        J  = dF/du (n x n, sparse; Dirichlet rows are identity rows)
    [ C^T  D ] [dy] = [g]        B  = [dF/ds_1 .. dF/ds_m, dF/dp] (n x k), k = m + 1
                                 C  = [dG_1/du .. dG_m/du, arclength row] (n x k), D (k x k)

A dense border would destroy the band (1D) or the fill-reducing ordering (2D) of a factorisation
of the whole matrix, so the engine never assembles it: one factorisation of J is shared by the
k + 1 right-hand sides J^{-1} f and J^{-1} B, and the k x k Schur complement S = D - C^T J^{-1} B
is solved densely (it is the same small matrix on every rank: all products are global PETSc dots).

Linear solves are a PETSc KSP under an options prefix per role (default `bif_corrector_`), so
`-bif_corrector_ksp_type gmres -bif_corrector_pc_type hypre` (command line or PETSC_OPTIONS)
replaces the default: a direct solver chosen by structure, PETSc's LU with reverse Cuthill-McKee
ordering for 1D meshes in serial (a band), MUMPS otherwise (nested-dissection PETSc LU where
MUMPS is missing).
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np
from petsc4py import PETSc

from bifurcation import _compat
from bifurcation.problem import BifurcationProblem

__all__ = ["State", "LinearSystem", "NewtonResult", "correct", "linear_solver", "default_solver"]

log = logging.getLogger(__name__)
_assemble = _compat.assemble
DENSE_LIMIT = 64  # serial field sizes up to this are solved as one dense bordered system


def default_solver(comm, tdim: int) -> dict:
    """The direct solver chosen by structure: {'pc_factor_mat_solver_type': ..., 'pc_factor_mat_ordering_type': ...}."""
    mumps = PETSc.Sys.hasExternalPackage("mumps")
    if comm.size == 1 and (tdim <= 1 or not mumps):
        return {"pc_factor_mat_solver_type": "petsc", "pc_factor_mat_ordering_type": "rcm" if tdim <= 1 else "nd"}
    return {"pc_factor_mat_solver_type": "mumps"}


def linear_solver(A: PETSc.Mat, prefix: str, tdim: int) -> PETSc.KSP:
    """A KSP for J with defaults set in code, so that the options database (prefix) overrides them."""
    ksp = PETSc.KSP().create(A.getComm())
    ksp.setOptionsPrefix(prefix)
    ksp.setType("preonly")
    pc = ksp.getPC()
    pc.setType("lu")
    choice = default_solver(A.getComm().tompi4py(), tdim)
    pc.setFactorSolverType(choice["pc_factor_mat_solver_type"])
    if "pc_factor_mat_ordering_type" in choice:
        pc.setFactorOrdering(choice["pc_factor_mat_ordering_type"])
        # J is singular exactly at folds (and, with bordering, at other singular points of the
        # field block): only an exactly zero pivot is an error, the refinement step copes with tiny ones.
        pc.setFactorPivot(zeropivot=0.0)
    ksp.setOperators(A)
    ksp.setFromOptions()
    return ksp


class State:
    """A point (u, s, p) of the extended space: field dofs, scalar unknowns, continued parameter."""

    __slots__ = ("u", "s", "p")

    def __init__(self, u: PETSc.Vec, s: np.ndarray, p: float):
        self.u, self.s, self.p = u, np.asarray(s, dtype=float), float(p)

    def copy(self) -> "State":
        return State(self.u.copy(), self.s.copy(), self.p)

    def axpy(self, alpha: float, other: "State") -> "State":
        """self += alpha * other, in place; returns self."""
        self.u.axpy(alpha, other.u)
        self.s = self.s + alpha * other.s
        self.p += alpha * other.p
        return self

    def scale(self, alpha: float) -> "State":
        self.u.scale(alpha)
        self.s = alpha * self.s
        self.p *= alpha
        return self

    def destroy(self) -> None:
        self.u.destroy()


class LinearSystem:
    """F, G and their derivatives at the problem's current values, and bordered solves with them.

    `parameter` is the continued parameter (its column dF/dp is the last border column).
    field_weight/N weights the field in the inner product of the extended space, so that
    arclength does not grow with the mesh.
    """

    def __init__(self, problem: BifurcationProblem, parameter: str, prefix: str = "bif_corrector_",
                 field_weight: float = 1.0, refine: int = 1):
        self.problem, self.parameter = problem, parameter
        self.m = problem.n_scalars
        self.A = _compat.create_matrix(problem.jacobian)
        self.b = _assemble.create_vector(problem.F)
        self.F_p, self.G_p = problem.parameter_forms(parameter)
        self.cols = [self.b.duplicate() for _ in range(self.m + 1)]  # dF/ds_k ..., dF/dp
        self.G_u = [self.b.duplicate() for _ in range(self.m)]
        self.G = np.zeros(self.m)
        self.D = np.zeros((self.m, self.m + 1))  # [dG/ds | dG/dp]
        self.weight = field_weight / problem.size()
        self.refine = refine
        # Tiny serial systems (0D problems on one cell) are solved densely with LAPACK's pivoting:
        # there block elimination gains nothing, and a nearly singular field block (a fold in the
        # field alone, bordered away by a scalar unknown) would cost it digits.
        self.dense = problem.comm.size == 1 and problem.size() <= DENSE_LIMIT
        self._J = None
        self.ksp = linear_solver(self.A, prefix, problem.u.function_space.mesh.topology.dim)
        self._Z = None
        self.counts = {"assemble_J": 0, "assemble_F": 0, "factor": 0, "solve": 0}
        self.seconds = {"assemble": 0.0, "factor": 0.0, "solve": 0.0}  # time inside dolfinx/PETSc

    # -- the state ----------------------------------------------------------------
    def state(self) -> State:
        """The problem's current values as a State (a copy)."""
        return State(self.problem.x.copy(), self.problem.get_scalars(), self.problem.get_parameter(self.parameter))

    def load(self, state: State) -> None:
        state.u.copy(self.problem.x)
        self.problem.x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        self.problem.set_scalars(state.s)
        self.problem.set_parameter(self.parameter, state.p)

    def zero_state(self) -> State:
        u = self.b.duplicate()
        u.set(0.0)
        return State(u, np.zeros(self.m), 0.0)

    def dot(self, a: State, b: State) -> float:
        """Weighted inner product of the extended space (global under MPI)."""
        return self.weight * a.u.dot(b.u) + float(a.s @ b.s) + a.p * b.p

    def norm(self, a: State) -> float:
        return float(np.sqrt(self.dot(a, a)))

    # -- assembly -------------------------------------------------------------------
    def _scalar(self, form) -> float:
        if form is None:
            return 0.0
        return self.problem.comm.allreduce(_compat.assemble_scalar(form))

    def _vector(self, vec: PETSc.Vec, form, bc_rows_zero: bool) -> None:
        with vec.localForm() as local:
            local.set(0.0)
        if form is not None:
            _assemble.assemble_vector(vec, form)
        vec.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        if bc_rows_zero:
            _assemble.set_bc(vec, self.problem.bcs, scale=0.0)

    def residual(self) -> None:
        """b = F (Dirichlet rows u - g) and G at the loaded state."""
        p = self.problem
        started = time.perf_counter()
        with self.b.localForm() as local:
            local.set(0.0)
        _assemble.assemble_vector(self.b, p.F)
        _assemble.apply_lifting(self.b, [p.jacobian], bcs=[p.bcs], x0=[p.x], scale=-1.0)
        self.b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        _assemble.set_bc(self.b, p.bcs, p.x, -1.0)
        self.G = np.array([self._scalar(form) for form in p.G])
        self.counts["assemble_F"] += 1
        self.seconds["assemble"] += time.perf_counter() - started

    def jacobian(self) -> None:
        """J (factorised), the border columns, the constraint rows and D, at the loaded state."""
        p = self.problem
        started = time.perf_counter()
        self.A.zeroEntries()
        _assemble.assemble_matrix(self.A, p.jacobian, bcs=p.bcs)
        self.A.assemble()
        for k in range(self.m):
            self._vector(self.cols[k], p.F_s[k], True)
            self._vector(self.G_u[k], p.G_u[k], False)
        self._vector(self.cols[self.m], self.F_p, True)
        for j in range(self.m):
            self.D[j, : self.m] = [self._scalar(form) for form in p.G_s[j]]
            self.D[j, self.m] = self._scalar(self.G_p[j])
        assembled = time.perf_counter()
        if self.dense:
            n = self.A.getSize()[0]
            self._J = self.A.getValues(range(n), range(n))
        else:
            self.ksp.setOperators(self.A)
            self.ksp.setUp()
        self.seconds["assemble"] += assembled - started
        self.seconds["factor"] += time.perf_counter() - assembled
        self._Z = None
        self.counts["assemble_J"] += 1
        self.counts["factor"] += 1

    # -- solves ----------------------------------------------------------------------
    def _solve(self, rhs: PETSc.Vec, out: PETSc.Vec) -> PETSc.Vec:
        started = time.perf_counter()
        self.ksp.solve(rhs, out)
        self.seconds["solve"] += time.perf_counter() - started
        reason = self.ksp.getConvergedReason()
        if reason < 0:
            raise np.linalg.LinAlgError(f"linear solve failed (KSP reason {reason})")
        self.counts["solve"] += 1
        return out

    def _columns(self):
        """Z = J^{-1} B for all border columns, computed once per factorisation."""
        if self._Z is None:
            self._Z = [self._solve(col, col.duplicate()) for col in self.cols]
        return self._Z

    def solve(self, row: State | None, f: PETSc.Vec, g: np.ndarray, h: float = 0.0, with_parameter: bool = True,
              refine: int | None = None) -> State:
        """Solve the bordered system; returns (du, ds, dp) as a State.

        Rows: J du + F_s ds + F_p dp = f;  G_u.du + G_s ds + G_p dp = g;  and, if with_parameter,
        <row, (du, ds, dp)> = h (row weighted like `dot`). Without the parameter, dp = 0 and
        the system is the Jacobian of (F, G) in (u, s) alone. `refine` steps of iterative
        refinement (default self.refine); Newton steps need none, the residual is recomputed anyway.
        """
        if self.dense:
            return self._dense(row, f, g, h, with_parameter)
        solution = self._eliminate(row, f, g, h, with_parameter)
        for _ in range(self.refine if refine is None else refine):
            # One step of iterative refinement makes block elimination stable even where J is
            # nearly singular (Govaerts & Pryce, 1993): solve again for the residual of the full system.
            r_f, r_g, r_h = self._bordered_residual(solution, row, f, g, h, with_parameter)
            correction = self._eliminate(row, r_f, r_g, r_h, with_parameter)
            solution.axpy(1.0, correction)
            correction.destroy()
            r_f.destroy()
        return solution

    def _dense(self, row, f, g, h, with_parameter) -> State:
        m, n = self.m, self._J.shape[0]
        k = m + 1 if with_parameter else m
        M = np.zeros((n + k, n + k))
        M[:n, :n] = self._J
        for j in range(k):
            M[:n, n + j] = self.cols[j].getArray(readonly=True)[:n]
        for i in range(m):
            M[n + i, :n] = self.G_u[i].getArray(readonly=True)[:n]
        M[n:n + m, n:] = self.D[:, :k]
        rhs = np.concatenate([f.getArray(readonly=True)[:n], g, [h] if with_parameter else []])
        if with_parameter:
            M[n + m, :n] = self.weight * row.u.getArray(readonly=True)[:n]
            M[n + m, n:n + m] = row.s
            M[n + m, n + m] = row.p
        try:
            y = np.linalg.solve(M, rhs)
        except np.linalg.LinAlgError as error:
            raise np.linalg.LinAlgError(f"singular bordered system ({error})") from None
        self.counts["solve"] += 1
        u = f.duplicate()
        u.getArray()[:n] = y[:n]
        u.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        return State(u, y[n:n + m], y[n + m] if with_parameter else 0.0)

    def _bordered_residual(self, x: State, row, f, g, h, with_parameter):
        m = self.m
        r = f.copy()
        Jx = f.duplicate()
        self.A.mult(x.u, Jx)
        r.axpy(-1.0, Jx)
        Jx.destroy()
        y = np.append(x.s, x.p) if with_parameter else x.s
        for j in range(len(y)):
            r.axpy(-y[j], self.cols[j])
        r_g = np.array([g[i] - self.G_u[i].dot(x.u) - self.D[i, : len(y)] @ y for i in range(m)])
        r_h = h - self.dot(row, x) if with_parameter else 0.0
        return r, r_g, r_h

    def _eliminate(self, row, f, g, h, with_parameter) -> State:
        m = self.m
        Z = self._columns()
        k = m + 1 if with_parameter else m
        z0 = self._solve(f, f.duplicate())
        rows = list(self.G_u)
        D = np.zeros((k, k))
        D[:m, :k] = self.D[:, :k]
        rhs = np.zeros(k)
        rhs[:m] = g
        if with_parameter:
            D[m, :m] = row.s
            D[m, m] = row.p
            rhs[m] = h
        # S = D - C^T Z, rhs - C^T z0 (global dots: every rank holds the same small system)
        S = D.copy()
        for i in range(k):
            r = rows[i] if i < m else row.u
            scale = 1.0 if i < m else self.weight
            rhs[i] -= scale * r.dot(z0)
            for j in range(k):
                S[i, j] -= scale * r.dot(Z[j])
        y = np.linalg.solve(S, rhs) if k else np.zeros(0)
        for j in range(k):
            z0.axpy(-y[j], Z[j])
        return State(z0, y[:m], y[m] if with_parameter else 0.0)

    def parameter_sensitivity(self, name: str) -> State:
        """d(u, s)/d(name) at fixed continued parameter: solves [J F_s; G_u G_s] w = -[F_q; G_q]."""
        F_q, G_q = self.problem.parameter_forms(name)
        f = self.b.duplicate()
        self._vector(f, F_q, True)
        f.scale(-1.0)
        g = -np.array([self._scalar(form) for form in G_q])
        out = self.solve(None, f, g, with_parameter=False)
        f.destroy()
        return out

    def destroy(self) -> None:
        self.ksp.destroy()
        self.A.destroy()
        for vec in [self.b, *self.cols, *self.G_u]:
            vec.destroy()
        if self._Z is not None:
            for vec in self._Z:
                vec.destroy()


@dataclass(frozen=True)
class NewtonResult:
    state: State
    iterations: int
    converged: bool
    reason: str = ""


def correct(system: LinearSystem, guess: State, row: State, target: float, max_iterations: int = 10,
            step_tolerance: float = 1e-10, divergence_factor: float = 2.0) -> NewtonResult:
    """Newton on F = 0, G = 0, <row, x> = target, from `guess` (not modified).

    Converged when the weighted Newton step is below step_tolerance (1 + |x|). On return the
    system holds J factorised at the last iterate but one (used for the tangent there).
    """
    x = guess.copy()
    previous = np.inf
    for iteration in range(1, max_iterations + 1):
        system.load(x)
        system.residual()
        system.jacobian()
        f = system.b.copy()
        f.scale(-1.0)
        try:
            dx = system.solve(row, f, -system.G, target - system.dot(row, x), refine=0)
        except np.linalg.LinAlgError as error:
            f.destroy()
            return NewtonResult(x, iteration, False, str(error))
        f.destroy()
        size = system.norm(dx)
        if not np.isfinite(size):
            dx.destroy()
            return NewtonResult(x, iteration, False, "non-finite Newton step")
        reference = 1.0 + system.norm(x)
        if iteration >= 2 and previous <= math.sqrt(step_tolerance) * reference and size > previous:
            # The steps grow again although the last one was already below sqrt(tolerance): the
            # iteration has reached the round-off floor of the solve (seen where a wide cluster's
            # core is weakly coupled, its u then moves by noise), and x, before this step, is as
            # converged as it gets. J is factorised at x itself.
            dx.destroy()
            system.load(x)
            reason = f"steps grew at round-off ({size / reference:.2g} after {previous / reference:.2g}): previous iterate kept"
            log.info("Newton at %s = %.10g: %s", system.parameter, x.p, reason)
            return NewtonResult(x, iteration, True, reason)
        x.axpy(1.0, dx)
        dx.destroy()
        if size <= step_tolerance * reference:
            system.load(x)
            return NewtonResult(x, iteration, True)
        # Next to a branch point the Jacobian is singular to within |lambda| and the component of
        # the solution along its kernel is fixed only to round-off/|lambda|: steps then stall at
        # that floor instead of shrinking. Below sqrt(tolerance) that is noise, not divergence.
        if iteration >= 3 and size <= math.sqrt(step_tolerance) * reference and size > 0.25 * previous:
            system.load(x)
            return NewtonResult(x, iteration, True, f"steps stalled at {size / reference:.2g} (nearly singular Jacobian)")
        if iteration >= 3 and size > divergence_factor * previous:
            return NewtonResult(x, iteration, False, f"Newton diverging (step {size:.3g} after {previous:.3g})")
        previous = size
    return NewtonResult(x, max_iterations, False, f"no convergence in {max_iterations} Newton iterations")


def block_solve(solve, cols, rows, D, f, g, Z=None):
    """[J B; C^T D] [x; y] = [f; g] by block elimination; `solve(rhs, out)` applies J^{-1} (or J^{-T}).

    cols (B) and rows (C) are lists of PETSc Vecs, D a k x k array, g a length-k array; Z, if given,
    is the list J^{-1} B (reused across right-hand sides). Returns (x, y).
    """
    k = len(cols)
    Z = Z if Z is not None else [solve(col, col.duplicate()) for col in cols]
    x = solve(f, f.duplicate())
    S = np.array(D, dtype=float).reshape(k, k).copy()
    rhs = np.array(g, dtype=float).copy()
    for i in range(k):
        rhs[i] -= rows[i].dot(x)
        for j in range(k):
            S[i, j] -= rows[i].dot(Z[j])
    y = np.linalg.solve(S, rhs) if k else np.zeros(0)
    for j in range(k):
        x.axpy(-y[j], Z[j])
    return x, y
