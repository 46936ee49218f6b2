"""Newton's corrector on bordered systems, and the engine's system of F, G with one continued parameter.

The extended systems of continuation have the form

    [ J    B ] [du]   [f]        J  = dF/du (n x n, sparse; Dirichlet rows are identity rows)
    [ C^T  D ] [dy] = [g]        B  = [dF/ds_1 .. dF/ds_m, dF/dp] (n x k), k = m + 1
                                 C  = [dG_1/du .. dG_m/du, arclength row] (n x k), D (k x k)

J is singular where the bordered matrix M is not: at a fold of the field alone, at the bulk
spinodal of a spatial homogeneous branch (the uniform mode), at branch points. How M is solved
is the bordered solver's business (`linear_solvers`: direct, bordering or krylov, chosen by
`LinearSolverSettings`); this module assembles the pieces (`Assembler`, once per Newton
iterate, shared by every solve and system at that iterate) and runs Newton (`correct`). The
arclength row is a border of M: M is factorised at the first solve after `jacobian()` and
reused while the row stays the same (a corrector's iterations and the tangent after them share
one row).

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
from bifurcation.fused import FusedForms, NotFusable
from bifurcation.linear_solvers import DENSE_LIMIT, LinearSolverSettings, bordered_solver
from bifurcation.problem import BifurcationProblem

__all__ = ["State", "BorderedSystem", "Assembler", "AssembledSystem", "LinearSystem", "NewtonResult", "correct", "same_state",
           "load_field", "global_scalar", "assemble_into", "DENSE_LIMIT"]

log = logging.getLogger(__name__)
_assemble = _compat.assemble

# Field dofs from which an Assembler fuses its rank-1 and rank-0 forms into one pass by default
# (`fused`). Below it the assembly is a small part of an iteration, and the fused kernel would only
# add a compilation (a few seconds, once per model variant) to short runs.
FUSED_FROM = 20_000


def load_field(problem: BifurcationProblem, u: PETSc.Vec, scalars) -> None:
    """Set the problem's field (owned dofs from u, ghosts updated) and scalar unknowns."""
    u.copy(problem.x)
    problem.x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
    problem.set_scalars(scalars)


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
    `cols`, `G_u`, `D` of its `Assembler`) with their own bordered solvers, whose transposed
    solves give left null vectors. Optional: `accepted()`, called at every accepted point if a system has it.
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

    def scaled_residual(self) -> float:
        """The residual at the state of the last `residual()` relative to the size of its terms (see
        `Assembler.scaled_residual`); needs `jacobian()` at the same state."""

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


class Assembler:
    """F, G, J, the border columns, the constraint rows and D of a problem with one continued
    parameter, assembled once per state and shared by every system and solver at that state.

    `parameter` is the continued parameter (its column dF/dp is the last border column).
    field_weight/N weights the field in the inner product of the extended space, so that
    arclength does not grow with the mesh. After `residual()`: `b` = F (Dirichlet rows u - g),
    `G` the m constraint values. After `jacobian()`: `A` = J (PETSc Mat, updated in place),
    `cols` the border columns [dF/ds_1 .. dF/ds_m, dF/dp], `G_u` the constraint rows dG_j/du
    (Vecs), `D` the m x (m + 1) array [dG/ds | dG/dp], and `jacobian_count` (= counts["assemble_J"])
    identifies the state J was assembled at: a consumer holding J (a preconditioner, an
    eigen-analysis) rebuilds what it derived from J when that number has changed.

    `fused` (None: from FUSED_FROM field dofs up, where the forms allow it) assembles F, the
    columns, the rows, G and D in one pass (`fused.FusedForms`), at `residual()`; `jacobian()` at
    the same state then assembles J alone. True insists (InputError where the forms cannot be fused).
    """

    def __init__(self, problem: BifurcationProblem, parameter: str, field_weight: float = 1.0,
                 fused: bool | None = None):
        self.problem, self.parameter = problem, parameter
        self.m = problem.n_scalars
        self.fused: FusedForms | None = None
        if fused:
            self.fused = FusedForms(problem, parameter)
        elif fused is None and problem.size() >= FUSED_FROM:
            try:
                self.fused = FusedForms(problem, parameter)
            except NotFusable as reason:
                log.debug("assembling form by form: %s", reason)
            except Exception as error:  # the fused form failed to build (its compilation, an element): nothing lost
                log.warning("assembling form by form: the fused form could not be built (%s)", error)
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

    @property
    def jacobian_count(self) -> int:
        return self.counts["assemble_J"]

    @property
    def tdim(self) -> int:
        return self.problem.u.function_space.mesh.topology.dim

    def dot(self, a: State, b: State) -> float:
        """Weighted inner product of the extended space (global under MPI)."""
        return self.weight * a.u.dot(b.u) + float(a.s @ b.s) + a.p * b.p

    def norm(self, a: State) -> float:
        return float(np.sqrt(self.dot(a, a)))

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
        if self.fused is not None:
            self.fused.assemble()
            self.fused.copy_residual(self.b)
        else:
            with self.b.localForm() as local:
                local.set(0.0)
            _assemble.assemble_vector(self.b, p.F)
        _compat.apply_lifting(self.b, [p.jacobian], bcs=[p.bcs], x0=[p.x], alpha=-1.0)
        self.b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        _compat.set_bc(self.b, p.bcs, p.x, -1.0)
        if self.fused is not None:
            self.G = self.fused.G.copy()
        else:
            self.G = np.array([self.scalar(form) for form in p.G])
        self.counts["assemble_F"] += 1
        self.seconds["assemble"] += time.perf_counter() - started

    def jacobian(self) -> None:
        """J, the border columns, the constraint rows and D at the loaded state."""
        p = self.problem
        started = time.perf_counter()
        self.matrix()
        if self.fused is not None:
            self._fused_borders()
        else:
            for k in range(self.m):
                self.vector(self.cols[k], p.F_s[k], True)
                self.vector(self.G_u[k], p.G_u[k], False)
            self.vector(self.cols[self.m], self.F_p, True)
            for j in range(self.m):
                self.D[j, : self.m] = [self.scalar(form) for form in p.G_s[j]]
                self.D[j, self.m] = self.scalar(self.G_p[j])
        self.seconds["assemble"] += time.perf_counter() - started

    def matrix(self) -> None:
        """J alone into `A` at the loaded state (Dirichlet rows identity rows), counted in
        `jacobian_count`; `jacobian()` does this and the borders."""
        self.A.zeroEntries()
        _assemble.assemble_matrix(self.A, self.problem.jacobian, bcs=self.problem.bcs)
        self.A.assemble()
        self.counts["assemble_J"] += 1

    def _fused_borders(self) -> None:
        """The columns, rows and D from the fused pass of `residual()` (again here if the state has
        changed since)."""
        fused = self.fused
        if not fused.current():
            fused.assemble()
        for k, col in enumerate(self.cols):
            fused.copy_column(k, col)
            _compat.set_bc(col, self.problem.bcs, alpha=0.0)
        for j, row in enumerate(self.G_u):
            fused.copy_row(j, row)
        self.D[:] = fused.D

    def scaled_residual(self) -> float:
        """The residual (F, G) at the loaded state relative to the size of its linearised terms,
        after `residual()` and `jacobian()` there:

            max( ||F||_inf / (||J||_inf (1 + |u|) + sum_k ||B_k||_inf (1 + |y|)),
                 max_j |G_j| / (||dG_j/du||_1 (1 + |u|) + ||D_j||_1 (1 + |y|)) ),

        |u| = ||u||_inf, |y| the largest of the scalar unknowns and the parameter, B the border
        columns [dF/ds, dF/dp]. It is the normwise backward error of the equations, like the step
        test's (1 + |x|): round-off in assembling F leaves about machine precision times a modest
        factor whatever the mesh (J's entries and the cancelled terms of F grow alike), where the
        first residual, the other choice, depends on the predictor's step. The borders count
        because J alone can vanish (a one-dof problem at its fold).
        """
        u = self.problem.x.norm(PETSc.NormType.INFINITY)
        y = max(float(np.max(np.abs(self.problem.get_scalars()), initial=0.0)),
                abs(self.problem.get_parameter(self.parameter)))
        inf = PETSc.NormType.INFINITY
        scale = self.A.norm(inf) * (1.0 + u) + sum(col.norm(inf) for col in self.cols) * (1.0 + y)
        F = self.b.norm(inf)
        value = F / scale if scale > 0 else F
        for G, row, D in zip(self.G, self.G_u, self.D):
            size = row.norm(PETSc.NormType.N1) * (1.0 + u) + float(np.abs(D).sum()) * (1.0 + y)
            value = max(value, abs(G) / size if size > 0 else abs(G))
        return float(value)

    def destroy(self) -> None:
        self.A.destroy()
        for vec in [self.b, *self.cols, *self.G_u]:
            vec.destroy()
        if self.fused is not None:
            self.fused.destroy()


class AssembledSystem:
    """The members a `BorderedSystem` on an `Assembler` (`self.assembly`, m scalar unknowns) shares."""

    assembly: Assembler
    m: int

    def zero_state(self) -> State:
        """A State of zeros (its own vectors)."""
        u = self.assembly.b.duplicate()
        u.set(0.0)
        return State(u, np.zeros(self.m), 0.0)

    def dot(self, a: State, b: State) -> float:
        """Weighted inner product of the extended space (global under MPI)."""
        return self.assembly.dot(a, b)

    def norm(self, a: State) -> float:
        return self.assembly.norm(a)

    def scalar(self, form) -> float:
        """A rank-0 form at the loaded state, summed over ranks (0 for None)."""
        return self.assembly.scalar(form)

    def vector(self, vec: PETSc.Vec, form, bc_rows_zero: bool) -> None:
        """A rank-1 form into vec (zero for None), ghost contributions summed; Dirichlet rows zeroed if asked."""
        self.assembly.vector(vec, form, bc_rows_zero)


class LinearSystem(AssembledSystem):
    """F, G and their derivatives at the problem's current values (an `Assembler`), and bordered
    solves with them (the engine's `BorderedSystem`).

    `A`, `b`, `cols`, `G_u`, `D`, `G`, `weight`, `counts`, `seconds` are the assembler's (see
    `Assembler`); `solver` is the bordered solver of the continuation system, built by
    `linear_solvers.bordered_solver(solver_settings, ...)`, and `ksp` its KSP (under `prefix`).
    """

    def __init__(self, problem: BifurcationProblem, parameter: str, prefix: str = "bif_corrector_",
                 field_weight: float = 1.0, solver_settings: LinearSolverSettings = LinearSolverSettings()):
        self.problem, self.parameter = problem, parameter
        self.assembly = Assembler(problem, parameter, field_weight)
        self.m = problem.n_scalars
        self.solver = bordered_solver(solver_settings, self.A, self.m + 1, prefix, self.assembly.tdim, self.counts,
                                      self.seconds)
        self.ksp = self.solver.ksp
        self._row_u = self.b.duplicate()  # the weighted field part of the factorised arclength row
        self._row: State | None = None  # the row of the current factorisation (None: none since jacobian())
        self._parameter_row = self.zero_state()  # dp = 0: the system in (u, s) alone
        self._parameter_row.p = 1.0

    A = property(lambda self: self.assembly.A)
    b = property(lambda self: self.assembly.b)
    cols = property(lambda self: self.assembly.cols)
    G_u = property(lambda self: self.assembly.G_u)
    D = property(lambda self: self.assembly.D)
    G = property(lambda self: self.assembly.G)
    weight = property(lambda self: self.assembly.weight)
    counts = property(lambda self: self.assembly.counts)
    seconds = property(lambda self: self.assembly.seconds)

    # -- the state ----------------------------------------------------------------
    def state(self) -> State:
        """The problem's current values as a State (a copy)."""
        return State(self.problem.x.copy(), self.problem.get_scalars(), self.problem.get_parameter(self.parameter))

    def load(self, state: State) -> None:
        load_field(self.problem, state.u, state.s)
        self.problem.set_parameter(self.parameter, state.p)

    # -- assembly -------------------------------------------------------------------
    def residual(self) -> None:
        """b = F (Dirichlet rows u - g) and G at the loaded state."""
        self.assembly.residual()

    def scaled_residual(self) -> float:
        return self.assembly.scaled_residual()

    def jacobian(self) -> None:
        """J, the border columns, the constraint rows and D at the loaded state (factorised at the next solve)."""
        self.assembly.jacobian()
        self._row = None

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
        for vec in [self._row_u, self._parameter_row.u]:
            vec.destroy()
        if self._row is not None:
            self._row.destroy()
        self.assembly.destroy()


def solving_every_step(newton: dict | None = None, **overrides) -> dict:
    """`correct`'s keyword arguments `newton` (with `overrides`) for locating an event or a branch
    point: every step solved (estimate=False), so that the tangent and the test functions at the
    located point come from J factorised there, not up to ESTIMATE_STEP_BOUND away."""
    return {**(newton or {}), **overrides, "estimate": False}


CONVERGED = "converged"
# The largest last solved step (relative to 1 + |x|) after which `correct` may accept without
# solving the confirming step: J is then factorised within this of the accepted state, and the
# tangent computed from it is as accurate (the test functions at the continuation's points use
# it; event location solves every step).
ESTIMATE_STEP_BOUND = 1e-8
# The contraction below which `correct` may bound the error left by the next step: well inside
# the quadratic regime, and apart from the stall test (steps shrinking by less than 4 times).
ESTIMATE_RATIO = 0.1


@dataclass(frozen=True)
class NewtonResult:
    """`reason`: CONVERGED, "stalled: ..." (accepted at a stall; see `correct`) or why it failed;
    `residual`: the scaled residual (`BorderedSystem.scaled_residual`) at the last iterate solved from;
    `iterations`: the Newton steps solved; `estimated`: the step that would have confirmed
    convergence was not solved, its size being bounded below tolerance by the contraction of the
    steps before it (see `correct`). `iterations + estimated` is then the count of steps a
    corrector that solves every step would have taken."""

    state: State
    iterations: int
    converged: bool
    reason: str = CONVERGED
    residual: float = float("nan")
    estimated: bool = False

    @property
    def stalled(self) -> bool:
        return self.converged and self.reason != CONVERGED


def correct(system: BorderedSystem, guess: State, row: State, target: float, max_iterations: int = 10,
            step_tolerance: float = 1e-10, residual_tolerance: float = 1e-10,
            divergence_factor: float = 2.0, estimate: bool = True) -> NewtonResult:
    """Newton on F = 0, G = 0, <row, x> = target, from `guess` (not modified).

    Converged (reason CONVERGED) when, at one iterate, the weighted Newton step is below
    step_tolerance (1 + |x|) and the scaled residual there (`system.scaled_residual()`, each
    equation against the size of its terms) below residual_tolerance: the step alone accepts a
    point whose residual is not small where J is nearly singular (the step is then small in the
    directions J resolves and says nothing of the residual). With `estimate`, also converged
    without solving the confirming step (`estimated`) when the residual is below
    residual_tolerance and the last two steps contract fast, r = |dx_k| / |dx_(k-1)| at most
    ESTIMATE_RATIO: if the steps go on contracting at least that fast, the error left after
    x_k + dx_k is at most |dx_k| r / (1 - r), and that bound must be below step_tolerance
    (1 + |x|). From a continuation predictor the steps typically run 1e-3, 1e-5, 1e-10, 1e-16
    (relative): the fourth solve, a factorisation with the direct solver, only confirms what the
    third step's contraction bounds. The step is not saved at the last allowed iteration (a
    corrector solving every step would fail there), nor where |dx_k| exceeds
    ESTIMATE_STEP_BOUND (1 + |x|): J stays factorised at x_k, that close to the accepted point,
    and the continuation's tangent there is solved with it. Event and branch-point location
    pass estimate=False (`solving_every_step`), so that the tangent at a located event is solved
    with J at the event.
    Accepted at a stall (reason
    "stalled: ...") when the steps stop shrinking below sqrt(step_tolerance) (1 + |x|), at the
    round-off floor of the solve next to a branch point, and the scaled residual is below
    sqrt(residual_tolerance); such points are counted by the continuation. On return the
    system holds J factorised at the last iterate but one (used for the tangent there).
    """
    x = guess.copy()
    previous = np.inf
    loose = math.sqrt(residual_tolerance)
    for iteration in range(1, max_iterations + 1):
        system.load(x)
        system.residual()
        system.jacobian()
        residual = system.scaled_residual()
        if not np.isfinite(residual):
            return NewtonResult(x, iteration, False, "non-finite residual", residual)
        f = system.b.copy()
        f.scale(-1.0)
        try:
            dx = system.solve(row, f, -system.G, target - system.dot(row, x))
        except np.linalg.LinAlgError as error:
            f.destroy()
            return NewtonResult(x, iteration, False, str(error), residual)
        f.destroy()
        size = system.norm(dx)
        if not np.isfinite(size):
            dx.destroy()
            return NewtonResult(x, iteration, False, "non-finite Newton step", residual)
        reference = 1.0 + system.norm(x)
        if iteration >= 2 and previous <= math.sqrt(step_tolerance) * reference and size > previous \
                and residual <= loose:
            # The steps grow again although the last one was already below sqrt(tolerance): the
            # iteration has reached the round-off floor of the solve (seen where a wide cluster's
            # core is weakly coupled, its u then moves by noise), and x, before this step, is as
            # converged as it gets. J is factorised at x itself.
            dx.destroy()
            system.load(x)
            reason = (f"stalled: steps grew at round-off ({size / reference:.2g} after {previous / reference:.2g}), "
                      f"previous iterate kept")
            log.info("Newton at %s = %.10g: %s", system.parameter, x.p, reason)
            return NewtonResult(x, iteration, True, reason, residual)
        x.axpy(1.0, dx)
        dx.destroy()
        if size <= step_tolerance * reference and residual <= residual_tolerance:
            system.load(x)
            return NewtonResult(x, iteration, True, CONVERGED, residual)
        if estimate and 2 <= iteration < max_iterations and residual <= residual_tolerance \
                and 0.0 < size <= ESTIMATE_STEP_BOUND * reference and size <= ESTIMATE_RATIO * previous:
            ratio = size / previous
            if size * ratio / (1.0 - ratio) <= step_tolerance * reference:
                system.load(x)
                return NewtonResult(x, iteration, True, CONVERGED, residual, estimated=True)
        # Next to a branch point the Jacobian is singular to within |lambda| and the component of
        # the solution along its kernel is fixed only to round-off/|lambda|: steps then stall at
        # that floor instead of shrinking. Below sqrt(tolerance) that is noise, not divergence.
        if iteration >= 3 and size <= math.sqrt(step_tolerance) * reference and size > 0.25 * previous \
                and residual <= loose:
            system.load(x)
            reason = f"stalled: steps at {size / reference:.2g} (nearly singular Jacobian)"
            return NewtonResult(x, iteration, True, reason, residual)
        if iteration >= 3 and size > divergence_factor * previous:
            return NewtonResult(x, iteration, False, f"Newton diverging (step {size:.3g} after {previous:.3g}, "
                                                  f"scaled residual {residual:.2g})", residual)
        previous = size
    return NewtonResult(x, max_iterations, False, f"no convergence in {max_iterations} Newton iterations "
                                                  f"(scaled residual {residual:.2g})", residual)
