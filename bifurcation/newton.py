"""Bordered Newton corrector: the whole bordered matrix, factorised by a direct solver that pivots.

The extended systems of continuation have the form

    [ J    B ] [du]   [f]        J  = dF/du (n x n, sparse; Dirichlet rows are identity rows)
    [ C^T  D ] [dy] = [g]        B  = [dF/ds_1 .. dF/ds_m, dF/dp] (n x k), k = m + 1
                                 C  = [dG_1/du .. dG_m/du, arclength row] (n x k), D (k x k)

J is singular where the bordered matrix M is not: at a fold of the field alone, at the bulk
spinodal of a spatial homogeneous branch (the uniform mode), at branch points. Block elimination
on a factorisation of J loses digits there (4e-2 relative on a Neumann problem with 1e3 cells;
refinement steps converge at a rate that degrades with the mesh and stall at 2e-8 on 1e5
cells), and MUMPS may refuse an exactly singular J under MPI (studies/bench_bordered.py,
docs/engine.md). So M is assembled whole
(`bordered.BorderedMatrix`; the fill-reducing ordering puts its k dense rows and columns last,
O(n k) fill) and factorised by an LU that pivots: KLU (SuiteSparse) for 1D meshes in serial,
MUMPS otherwise. Serial systems of at most 64 field dofs (0D problems on one cell) are solved
densely by LAPACK. The arclength row is a border of M: M is factorised at the first solve after
`jacobian()` and reused while the row stays the same (a corrector's iterations and the tangent
after them share one row).

The KSP of M has an options prefix per role (default `bif_corrector_`), so
`-bif_corrector_ksp_type gmres -bif_corrector_pc_type ilu` (command line or PETSC_OPTIONS)
replaces the default direct solver; the options apply to the whole bordered matrix M.

`BorderedSystem` is the interface the continuation loop, events and fold curves use; `LinearSystem`
is the engine's implementation, `fold_curve.FoldSystem` another.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

from bifurcation import _compat
from bifurcation.bordered import BorderedMatrix
from bifurcation.problem import BifurcationProblem

__all__ = ["State", "BorderedSystem", "BorderedSolver", "LinearSystem", "NewtonResult", "correct", "linear_solver",
           "default_solver", "same_state", "load_field"]

log = logging.getLogger(__name__)
_assemble = _compat.assemble
DENSE_LIMIT = 64  # serial field sizes up to this are solved as one dense bordered system


def default_solver(comm, tdim: int) -> dict:
    """The direct solver chosen by structure: {'pc_factor_mat_solver_type': ..., 'pc_factor_mat_ordering_type': ...}.

    Every choice but the last pivots. MUMPS, with the QAMD ordering (set in `linear_solver`),
    which recognises the border's quasi-dense rows and orders them last. KLU pivots by partial
    pivoting across the dense border rows, which can fill the factor completely: on the granular
    1D problem at 2e4 cells a KLU factorisation took 28 s, MUMPS with QAMD 0.05 s; it is the choice
    only without MUMPS, and PETSc's own LU, which does not pivot, only without either.
    """
    if PETSc.Sys.hasExternalPackage("mumps"):
        return {"pc_factor_mat_solver_type": "mumps"}
    if comm.size == 1 and tdim <= 1 and PETSc.Sys.hasExternalPackage("suitesparse"):
        return {"pc_factor_mat_solver_type": "klu"}
    return {"pc_factor_mat_solver_type": "petsc", "pc_factor_mat_ordering_type": "nd"}


def linear_solver(comm, prefix: str, tdim: int) -> PETSc.KSP:
    """A KSP (operators set later) with defaults set in code, so that the options database (prefix) overrides them."""
    ksp = PETSc.KSP().create(comm)
    ksp.setOptionsPrefix(prefix)
    ksp.setType("preonly")
    pc = ksp.getPC()
    pc.setType("lu")
    choice = default_solver(comm.tompi4py(), tdim)
    pc.setFactorSolverType(choice["pc_factor_mat_solver_type"])
    if "pc_factor_mat_ordering_type" in choice:
        pc.setFactorOrdering(choice["pc_factor_mat_ordering_type"])
    ksp.setFromOptions()
    return ksp


WORKSPACE_RETRIES = 3  # MUMPS workspace doublings tried before a factorisation counts as failed


def mumps_defaults(prefix: str) -> None:
    """MUMPS's settings for bordered matrices, under `prefix` unless the user set them. Called just
    before the first factorisation, so that every option set is read (PETSc reports options set
    and never read, and a run on the dense path never factorises)."""
    default_option(f"{prefix}mat_mumps_icntl_7", 6)  # QAMD: see default_solver
    # MUMPS sizes its workspace from the analysis; pivoting off the diagonal in the border's zero
    # block can outgrow that estimate (INFOG(1) = -9, seen next to the bulk spinodal at L = 800)
    default_option(f"{prefix}mat_mumps_icntl_14", 100)
    # a stricter pivot threshold (0.5 instead of 0.01): with MUMPS's default the corrector's steps
    # stalled at a noise floor of ~1e-6 on wide elastic clusters (R = 0, L = 200) and faked a fold
    # there; two steps of iterative refinement (ICNTL(10) = 2) cured it too but cost 10% more
    default_option(f"{prefix}mat_mumps_cntl_1", 0.5)


def load_field(problem: BifurcationProblem, u: PETSc.Vec, scalars) -> None:
    """Set the problem's field (owned dofs from u, ghosts updated) and scalar unknowns."""
    u.copy(problem.x)
    problem.x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
    problem.set_scalars(scalars)


def default_option(name: str, value) -> None:
    """Set a PETSc option unless the user did (command line or PETSC_OPTIONS)."""
    options = PETSc.Options()
    if not options.hasName(name):
        options.setValue(name, value)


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


class BorderedSystem(Protocol):
    """What continuation (`continuation.run`), events and fold curves ask of a system.

    A system holds a problem at loaded values, the extended unknowns x = (u, s, p) as `State`s
    (s: the m scalar unknowns the engine sees, p: the continued parameter), and solves the
    bordered Jacobian of (F, G) extended by one row. `LinearSystem` is the engine's; fold
    curves (`fold_curve.FoldSystem`) build another on a LinearSystem's assembled pieces (`A`,
    `cols`, `G_u`, `D`) with their own `BorderedSolver`s, whose transposed solves give left
    null vectors. Optional: `accepted()`, called at every accepted point if a system has it.
    `parameter_sensitivity` is needed only by `events.SensitivityZero` (FoldSystem has none).
    """

    problem: BifurcationProblem
    parameter: str  # the continued parameter
    m: int  # number of scalar unknowns (entries of State.s)
    b: PETSc.Vec  # F at the loaded state (after `residual`), Dirichlet rows u - g
    G: np.ndarray  # the m constraint values at the loaded state (after `residual`)
    weight: float  # field weight of the inner product (field_weight / number of field dofs)
    counts: dict  # assemble_J, assemble_F, factor, solve: how many so far
    seconds: dict  # assemble, factor, solve: seconds inside dolfinx/PETSc so far

    def state(self) -> State:
        """The problem's current values as a State (a copy)."""

    def load(self, state: State) -> None:
        """Set the problem's values (field, scalars, parameter) to `state`."""

    def zero_state(self) -> State:
        """A State of zeros (its own vectors)."""

    def dot(self, a: State, b: State) -> float:
        """The weighted inner product of the extended space (global under MPI)."""

    def norm(self, a: State) -> float:
        """sqrt(dot(a, a))."""

    def residual(self) -> None:
        """Assemble b = F and G at the loaded state."""

    def jacobian(self) -> None:
        """Assemble the bordered Jacobian at the loaded state (factorised at the next `solve`)."""

    def solve(self, row: State | None, f: PETSc.Vec, g: np.ndarray, h: float = 0.0,
              with_parameter: bool = True) -> State:
        """The bordered system at the state of the last `jacobian()`: J du + F_s ds + F_p dp = f,
        G_u.du + G_s ds + G_p dp = g, and <row, (du, ds, dp)> = h; without the parameter,
        dp = 0 and the last row is dropped (row may be None). Returns (du, ds, dp)."""

    def scalar(self, form) -> float:
        """A rank-0 form assembled at the loaded state (global; 0 for None)."""

    def vector(self, vec: PETSc.Vec, form, bc_rows_zero: bool) -> None:
        """A rank-1 form assembled into vec (ghosts summed), Dirichlet rows zeroed if asked."""

    def parameter_sensitivity(self, name: str) -> State:
        """d(u, s)/d(name) at fixed continued parameter (used by `events.SensitivityZero`)."""


def global_scalar(problem: BifurcationProblem, form) -> float:
    """A rank-0 form at the problem's loaded state, summed over ranks (0 for None)."""
    if form is None:
        return 0.0
    return problem.comm.allreduce(_compat.assemble_scalar(form))


def assemble_into(problem: BifurcationProblem, vec: PETSc.Vec, form, bc_rows_zero: bool) -> None:
    """A rank-1 form into vec (zero for None), ghost contributions summed; Dirichlet rows zeroed if asked."""
    with vec.localForm() as local:
        local.set(0.0)
    if form is not None:
        _assemble.assemble_vector(vec, form)
    vec.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    if bc_rows_zero:
        _compat.set_bc(vec, problem.bcs, alpha=0.0)


def same_state(a: State, b: State, comm) -> bool:
    """a == b exactly, on every rank (one collective)."""
    local = bool(a.p == b.p and np.array_equal(a.s, b.s)
                 and np.array_equal(a.u.getArray(readonly=True), b.u.getArray(readonly=True)))
    return comm.allreduce(local, op=MPI.LAND)


class BorderedSolver:
    """[J B; C^T D] [x; y] = [f; g] with k borders: factorised whole by `factor`, then any number of
    solves, also with the transpose. Field vectors are ghosted like J's; y has k entries, the same
    on every rank. Serial systems with at most DENSE_LIMIT field dofs are solved by LAPACK."""

    def __init__(self, J: PETSc.Mat, k: int, prefix: str, tdim: int, counts: dict, seconds: dict):
        self.J, self.k = J, k
        self.counts, self.seconds = counts, seconds
        comm = J.getComm()
        self.dense = comm.size == 1 and J.getSize()[0] <= DENSE_LIMIT
        self.ksp = linear_solver(comm, prefix, tdim)
        self.prefix = prefix
        self.matrix: BorderedMatrix | None = None  # created at the first factorisation: some systems never solve
        self._M = self._rhs = self._out = None
        self._failed = False

    def factor(self, cols, rows, D: np.ndarray) -> None:
        """M from J's current values, border columns B (k Vecs), border rows C (k Vecs) and D (k x k)."""
        started = time.perf_counter()
        if self.dense:
            n = self.J.getSize()[0]
            M = np.zeros((n + self.k, n + self.k))
            M[:n, :n] = self.J.getValues(range(n), range(n))
            for j, col in enumerate(cols):
                M[:n, n + j] = col.getArray(readonly=True)[:n]
            for i, row in enumerate(rows):
                M[n + i, :n] = row.getArray(readonly=True)[:n]
            M[n:, n:] = D
            self._M = M
        else:
            if self.matrix is None:
                self.matrix = BorderedMatrix(self.J, self.k)
                self._rhs, self._out = self.matrix.vector(), self.matrix.vector()
                if self.ksp.getPC().getFactorSolverType() == "mumps":
                    mumps_defaults(self.prefix)
            if self._failed:
                # PETSc's MUMPS interface skips every numeric factorisation after a failed one (its
                # MatFactorNumeric returns at once while INFOG(1) < 0), so that one singular matrix
                # (a branch point's location landing on a multiple zero eigenvalue) failed every
                # later solve: start afresh
                self.ksp.reset()
                self._failed = False
            self.ksp.setOperators(self.matrix.update(self.J, cols, rows, D))
            try:
                self.ksp.setUp()
            except PETSc.Error as error:
                self._failed = True
                raise np.linalg.LinAlgError(f"factorisation of the bordered matrix failed (PETSc error {error.ierr})") from None
        self.counts["factor"] += 1
        self.seconds["factor"] += time.perf_counter() - started

    def solve(self, f: PETSc.Vec, g: np.ndarray, transpose: bool = False) -> tuple[PETSc.Vec, np.ndarray]:
        """(x, y) for the right-hand side (f, g), with M^T if `transpose`; x is a new Vec like f."""
        started = time.perf_counter()
        x = f.duplicate()
        if self.dense:
            n = self._M.shape[0] - self.k
            try:
                xy = np.linalg.solve(self._M.T if transpose else self._M, np.concatenate([f.getArray(readonly=True)[:n], g]))
            except np.linalg.LinAlgError as error:
                raise np.linalg.LinAlgError(f"singular bordered system ({error})") from None
            x.getArray()[:n] = xy[:n]
            x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
            y = xy[n:]
        else:
            self.matrix.join(f, g, self._rhs)
            for _ in range(WORKSPACE_RETRIES + 1):
                (self.ksp.solveTranspose if transpose else self.ksp.solve)(self._rhs, self._out)
                reason = self.ksp.getConvergedReason()
                if reason >= 0 or not self._more_workspace():
                    break
            if reason < 0:
                self._failed = True
                raise np.linalg.LinAlgError(f"bordered solve failed (KSP reason {reason})")
            y = self.matrix.split(self._out, x)
        self.counts["solve"] += 1
        self.seconds["solve"] += time.perf_counter() - started
        return x, y

    def _more_workspace(self) -> bool:
        """After a failed factorisation: if MUMPS ran out of workspace (INFOG(1) = -8 or -9: its
        estimate from the analysis fell short once pivoting delayed rows of the border's zero
        block), double ICNTL(14) and factorise again from the analysis on; True if it did."""
        pc = self.ksp.getPC()
        if pc.getFactorSolverType() != "mumps":
            return False
        factor = pc.getFactorMatrix()
        code = factor.getMumpsInfog(1)
        if code not in (-8, -9):
            return False
        relaxation = 2 * max(factor.getMumpsIcntl(14), 20)
        log.info("MUMPS workspace too small (INFOG(1) = %d): ICNTL(14) -> %d, factorising again", code, relaxation)
        PETSc.Options()[f"{self.prefix}mat_mumps_icntl_14"] = relaxation
        self.counts["workspace_retries"] = self.counts.get("workspace_retries", 0) + 1
        pc.reset()
        self.ksp.setOperators(self.matrix.mat)
        self.ksp.setUp()
        return True

    def destroy(self) -> None:
        self.ksp.destroy()
        if self.matrix is not None:
            self.matrix.destroy()
            for vec in (self._rhs, self._out):
                if vec is not None:
                    vec.destroy()


class LinearSystem:
    """F, G and their derivatives at the problem's current values, and bordered solves with them
    (the engine's `BorderedSystem`).

    `parameter` is the continued parameter (its column dF/dp is the last border column).
    field_weight/N weights the field in the inner product of the extended space, so that
    arclength does not grow with the mesh. After `jacobian()`: `A` holds J (PETSc Mat), `cols`
    the border columns [dF/ds_1 .. dF/ds_m, dF/dp], `G_u` the constraint rows dG_j/du (Vecs),
    `D` the m x (m + 1) array [dG/ds | dG/dp]; `solver` is the `BorderedSolver` of the
    continuation system and `ksp` its KSP (under `prefix`).
    """

    def __init__(self, problem: BifurcationProblem, parameter: str, prefix: str = "bif_corrector_",
                 field_weight: float = 1.0):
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
        self.counts = {"assemble_J": 0, "assemble_F": 0, "factor": 0, "solve": 0}
        self.seconds = {"assemble": 0.0, "factor": 0.0, "solve": 0.0}  # time inside dolfinx/PETSc
        self.solver = BorderedSolver(self.A, self.m + 1, prefix, problem.u.function_space.mesh.topology.dim,
                                     self.counts, self.seconds)
        self.ksp = self.solver.ksp
        self._row_u = self.b.duplicate()  # the weighted field part of the factorised arclength row
        self._row: State | None = None  # the row of the current factorisation (None: none since jacobian())
        self._parameter_row = self.zero_state()  # dp = 0: the system in (u, s) alone
        self._parameter_row.p = 1.0

    # -- the state ----------------------------------------------------------------
    def state(self) -> State:
        """The problem's current values as a State (a copy)."""
        return State(self.problem.x.copy(), self.problem.get_scalars(), self.problem.get_parameter(self.parameter))

    def load(self, state: State) -> None:
        load_field(self.problem, state.u, state.s)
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
    def scalar(self, form) -> float:
        """A rank-0 form at the loaded state, summed over ranks (0 for None)."""
        return global_scalar(self.problem, form)

    def vector(self, vec: PETSc.Vec, form, bc_rows_zero: bool) -> None:
        """A rank-1 form into vec (zero for None), ghost contributions summed; Dirichlet rows zeroed if asked."""
        assemble_into(self.problem, vec, form, bc_rows_zero)

    def residual(self) -> None:
        """b = F (Dirichlet rows u - g) and G at the loaded state."""
        p = self.problem
        started = time.perf_counter()
        with self.b.localForm() as local:
            local.set(0.0)
        _assemble.assemble_vector(self.b, p.F)
        _compat.apply_lifting(self.b, [p.jacobian], bcs=[p.bcs], x0=[p.x], alpha=-1.0)
        self.b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        _compat.set_bc(self.b, p.bcs, p.x, -1.0)
        self.G = np.array([self.scalar(form) for form in p.G])
        self.counts["assemble_F"] += 1
        self.seconds["assemble"] += time.perf_counter() - started

    def jacobian(self) -> None:
        """J, the border columns, the constraint rows and D at the loaded state (factorised at the next solve)."""
        p = self.problem
        started = time.perf_counter()
        self.A.zeroEntries()
        _assemble.assemble_matrix(self.A, p.jacobian, bcs=p.bcs)
        self.A.assemble()
        for k in range(self.m):
            self.vector(self.cols[k], p.F_s[k], True)
            self.vector(self.G_u[k], p.G_u[k], False)
        self.vector(self.cols[self.m], self.F_p, True)
        for j in range(self.m):
            self.D[j, : self.m] = [self.scalar(form) for form in p.G_s[j]]
            self.D[j, self.m] = self.scalar(self.G_p[j])
        self.seconds["assemble"] += time.perf_counter() - started
        self._row = None
        self.counts["assemble_J"] += 1

    # -- solves ----------------------------------------------------------------------
    def solve(self, row: State | None, f: PETSc.Vec, g: np.ndarray, h: float = 0.0, with_parameter: bool = True) -> State:
        """Solve the bordered system; returns (du, ds, dp) as a State.

        Rows: J du + F_s ds + F_p dp = f;  G_u.du + G_s ds + G_p dp = g;  and, if with_parameter,
        <row, (du, ds, dp)> = h (row weighted like `dot`). Without the parameter, dp = 0 and
        the system is the Jacobian of (F, G) in (u, s) alone: the last row is dp = 0.
        """
        if not with_parameter:
            row, h = self._parameter_row, 0.0
        if self._row is None or not same_state(self._row, row, self.problem.comm):
            row.u.copy(self._row_u)
            self._row_u.scale(self.weight)
            self.solver.factor(self.cols, [*self.G_u, self._row_u], np.vstack([self.D, np.append(row.s, row.p)]))
            if self._row is not None:
                self._row.destroy()
            self._row = row.copy()
        u, y = self.solver.solve(f, np.append(g, h))
        return State(u, y[: self.m], y[self.m] if with_parameter else 0.0)

    def parameter_sensitivity(self, name: str) -> State:
        """d(u, s)/d(name) at fixed continued parameter: solves [J F_s; G_u G_s] w = -[F_q; G_q]."""
        F_q, G_q = self.problem.parameter_forms(name)
        f = self.b.duplicate()
        self.vector(f, F_q, True)
        f.scale(-1.0)
        g = -np.array([self.scalar(form) for form in G_q])
        out = self.solve(None, f, g, with_parameter=False)
        f.destroy()
        return out

    def destroy(self) -> None:
        self.solver.destroy()
        self.A.destroy()
        for vec in [self.b, *self.cols, *self.G_u, self._row_u, self._parameter_row.u]:
            vec.destroy()
        if self._row is not None:
            self._row.destroy()


@dataclass(frozen=True)
class NewtonResult:
    state: State
    iterations: int
    converged: bool
    reason: str = ""


def correct(system: BorderedSystem, guess: State, row: State, target: float, max_iterations: int = 10,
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
            dx = system.solve(row, f, -system.G, target - system.dot(row, x))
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
