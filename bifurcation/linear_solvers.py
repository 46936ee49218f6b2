"""Bordered linear solvers: [[J, B], [C^T, D]] [x; y] = [f; g] with k borders, by one of three strategies.

    J  n x n field matrix (PETSc AIJ, updated in place by its owner)
    B  n x k border columns, C^T k x n border rows (k Vecs each, ghosted like J's), D k x k

Every solver follows `BorderedLinearSolver`: `factor(cols, rows, D)` at J's current values, then
any number of `solve(f, g, transpose=False) -> (x, y)`; x is a new Vec like f, y has k entries,
the same on every rank. A solver that cannot reach its accuracy raises `numpy.linalg.LinAlgError`
naming the PETSc reason; it never returns an unconverged result. `bordered_solver(settings, ...)`
builds the one chosen by `LinearSolverSettings.strategy`:

direct     M assembled whole (`bordered.BorderedMatrix`) and factorised by an LU that pivots
           (MUMPS, else KLU in serial 1D, else PETSc's LU); serial systems of at most
           DENSE_LIMIT field dofs densely by LAPACK. Exact where J is singular and M is not.
bordering  a KSP on J alone (default GMRES preconditioned by hypre BoomerAMG) inside block
           elimination on J + B W C^T, with iterative refinement on the residual of the whole
           bordered system until it is below `rtol` of the right-hand side. The rank-k term,
           W = diag(w_j), w_j = ||J||_inf / (||B_j|| ||C_j||), deflates J's kernel: where M is
           regular, [J B] has full row rank and [J; C^T] full column rank, so J + B W C^T is
           regular for all but exceptional W even where J is exactly singular (the bulk
           spinodal, every branch point), and the elimination is exact algebra for any W:
               S = D - C^T Z,   Z = Jw^{-1} B (I + W D),   Jw = J + B W C^T,
               y = S^{-1}(g - C^T q),   x = q - Z y,   q = Jw^{-1}(f + B W g).
           The KSP's operator is Jw (a shell: J's product plus k rank-one terms) and its
           preconditioner is built from J, so any PETSc preconditioner for J applies.
krylov     FGMRES on the whole of M (a shell operator: J's product and the borders), right-
           preconditioned by block elimination with hypre BoomerAMG (P) on J:
               q = P^{-1} r_u,   y = S^{-1}(r_g - C^T q),   x = q - Z y,
               Z = P^{-1} B,   S = D - C^T Z   (k applications of P once per factorisation),
           which is [P B; C^T D]^{-1} exactly: one application of P per iteration, and M^{-1}
           itself where P = J. Refined on M's true residual like `bordering`.

PETSc options: each solver's KSP has the options prefix it is given (`bif_corrector_` for the
continuation corrector, `bif_fold_` for fold curves), so `-bif_corrector_ksp_type ...`,
`-bif_corrector_pc_type ...` (for krylov `-bif_corrector_field_pc_type ...`, J's preconditioner) override
the defaults set here in code. Nothing is written into the global options database, with one
exception scoped to a setUp: MUMPS's ICNTL(7), which PETSc 3.18 drops when set on the factor
matrix (measured: INFOG(7) shows its own AMF), goes through a temporary option under the
solver's prefix, set only if the user did not, and removed right after.
"""
from __future__ import annotations

import contextlib
import logging
import math
import time
from dataclasses import dataclass, replace
from typing import Protocol, Sequence

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

from bifurcation import resources
from bifurcation.bordered import BorderedLayout, BorderedMatrix
from bifurcation.errors import InputError

__all__ = ["LinearSolverSettings", "BorderedLinearSolver", "DirectSolver", "BorderingSolver", "KrylovSolver",
           "FallbackSolver",
           "bordered_solver", "default_solver", "mumps_defaults", "shift_invert_factorization",
           "MUMPS_CONTROLS", "SHIFT_INVERT_MUMPS", "INERTIA_MUMPS", "DENSE_LIMIT", "STRATEGIES"]

log = logging.getLogger(__name__)

DENSE_LIMIT = 64  # serial field sizes up to this are solved as one dense bordered system
STRATEGIES = ("direct", "bordering", "krylov")
PRECONDITIONERS = ("hypre", "gamg")
REUSE_MAX_ITERATIONS = 10  # GMRES iterations on a reused factorisation before it is made afresh
REUSE_RTOL = 1e-14  # GMRES on a reused factorisation: as close to a fresh LU's backward error as GMRES gets
RATE_TEST_FROM = 30  # Krylov iterations before an iterative strategy's solve may be given up for its rate
# ... and only where that rate needs more than twice max_it: GMRES on an indefinite J can sit on a
# plateau before it converges (at 3e4 unknowns, f = 0.85: 3e-4 from iteration 25 to 100, 5e-11 at 516)
RATE_TEST_MARGIN = 2.0
WORKSPACE_RETRIES = 3  # MUMPS workspace doublings tried before a factorisation counts as failed

# MUMPS's settings for bordered matrices (ICNTL/CNTL number: value), the one place they are set.
# ICNTL(7) = 6, QAMD: recognises the border's quasi-dense rows and orders them last (with KLU's
#   partial pivoting across them a factorisation at 2e4 1D cells took 28 s, MUMPS with QAMD 0.05 s).
# ICNTL(14) = 100: twice the estimated workspace; pivoting off the diagonal in the border's zero
#   block can outgrow the estimate (INFOG(1) = -9 next to the bulk spinodal at L = 800), and a
#   shortfall is still retried with double (WORKSPACE_RETRIES, for that solver only).
# CNTL(1) = 0.5, a stricter pivot threshold than MUMPS's 0.01: with 0.01 the corrector's steps
#   stalled at a noise floor of ~1e-6 on wide elastic clusters (R = 0, L = 200) and faked a fold;
#   two steps of iterative refinement (ICNTL(10) = 2) cured it too but cost 10% more.
# Measured (`python -m studies.bench_bordered --mumps 290`: the granular system on a 2D P1
#   rectangle, 101387 unknowns, homogeneous f = 0.6 / 0.85, serial, 17 Dec 2026 under a load
#   average of 10 on 2 cores): analysis and first factorisation 1.9-2.0 s with QAMD (6), 24-38 s
#   with AMD (0), 92-123 s with MUMPS's automatic choice (7); numeric refactorisations 1.4-1.8 s
#   and solves 0.19-0.24 s with all three. CNTL(1) = 0.5 costs no more than 0.01 there
#   (1.45-1.52 s against 1.52-1.75 s per factorisation, within the noise) and leaves a smaller
#   residual at f = 0.85 (4.3e-13 against 3.1e-12 relative with QAMD; 1e-14 for both at 0.6).
MUMPS_CONTROLS = {"icntl": {7: 6, 14: 100}, "cntl": {1: 0.5}}
# Shift-and-invert's factorisation of the eigen-analysis (`bifurcation.eigen`): ICNTL(14) and (7) as
#   above; ICNTL(10) = 2, two steps of iterative refinement: without them the solves on wide
#   clusters were inexact enough that the eigen-solves returned spurious eigenvalues of order one at
#   isolated points (the 1D switched branches of L = 200, 800 cells, MUMPS forced: 20 false changes
#   of the unstable count on one half; none with refinement, as with KLU; a pivot threshold of 0.5
#   removed them at L = 100 but not at L = 200, and no scaling made it worse), and the branch took
#   28 s instead of 39 s (fewer confirmations).
SHIFT_INVERT_MUMPS = {"icntl": {7: 6, 14: 100, 10: 2}}
# The symmetric factorisation that counts an eigen-analysis's inertia: MUMPS reports the inertia
#   only with null-pivot detection, ICNTL(24) = 1 (K is exactly singular at branch points), and in
#   parallel only without ScaLAPACK at the root front, ICNTL(13) = 1.
INERTIA_MUMPS = {"icntl": {7: 6, 14: 100, 24: 1, 13: 1}}
KLU_LIMIT = 2000  # serial 1D field sizes up to this factorise shift-and-invert with KLU


@dataclass(frozen=True)
class LinearSolverSettings:
    """How bordered systems are solved (see the module's doc for the strategies).

    strategy         "direct" (default: exact, robust, memory grows with the factor),
                     "bordering" (KSP on J, block elimination with refinement) or
                     "krylov" (KSP on the whole bordered matrix, block-elimination preconditioner)
    rtol             bordering, krylov: the relative residual of the whole bordered system
                     (||[f; g] - M [x; y]|| / ||[f; g]||) a solve must reach, default 1e-12, or
                     else its round-off in every entry, in the max-norm: 100 eps (||J|| ||x|| +
                     ||B|| ||y||) in the field's rows, 100 eps (||C||_1 ||x|| + ||D|| ||y||) in the
                     border's (their products summed pairwise)
    inner_rtol       bordering, krylov: the KSP's relative tolerance in each solve (default
                     1e-10; the refinement makes up the rest); -<prefix>ksp_rtol overrides it
    max_iterations   bordering, krylov: KSP iterations per solve (default 1000)
    max_refinements  bordering, krylov: refinement steps per solve beyond the first (default 10)
    preconditioner   bordering, krylov: J's preconditioner, "hypre" (BoomerAMG, default) or "gamg"
                     (-<prefix>pc_type overrides it under bordering, -<prefix>field_pc_type under krylov)
    fallback         bordering, krylov: where a solve fails (GMRES breaking down on an indefinite J
                     deep in the unstable range, seen on the granular gas past its spinodal), solve
                     that system again by the direct strategy if its factorisation fits in memory,
                     else by the same strategy with GAMG in place of BoomerAMG; logged and counted
                     (counts["fallbacks"], of which counts["fallbacks_gamg"] by GAMG); default True
    reuse_factor     direct: keep M's last factorisation across `factor` calls as the preconditioner
                     of GMRES on the current M, and factorise again only when the solves since the
                     last factorisation have taken more than `reuse_budget` GMRES iterations beyond
                     one each, or a solve does not converge (`DirectSolver`); default False (every
                     `factor` factorises)
    reuse_budget     with reuse_factor: those extra iterations, about what a factorisation costs in
                     solves (default 8)
    """

    strategy: str = "direct"
    rtol: float = 1e-12
    inner_rtol: float = 1e-10
    max_iterations: int = 1000
    max_refinements: int = 10
    shift: float = 1e-4
    preconditioner: str = "hypre"
    fallback: bool = True
    reuse_factor: bool = False
    reuse_budget: int = 8

    def __post_init__(self):
        if self.strategy not in STRATEGIES:
            raise InputError(f"linear solver strategy {self.strategy!r} must be one of {', '.join(STRATEGIES)}")
        for name in ("rtol", "inner_rtol"):
            value = getattr(self, name)
            if not (np.isfinite(value) and 0 < value < 1):
                raise InputError(f"linear solver setting {name} = {value!r} must lie in (0, 1)")
        if self.preconditioner not in PRECONDITIONERS:
            raise InputError(f"linear solver preconditioner {self.preconditioner!r} must be one of "
                             f"{', '.join(PRECONDITIONERS)}")
        if int(self.reuse_budget) < 0:
            raise InputError(f"linear solver setting reuse_budget = {self.reuse_budget!r} must be >= 0")
        if int(self.max_iterations) < 1 or int(self.max_refinements) < 0:
            raise InputError(f"linear solver max_iterations = {self.max_iterations!r} must be >= 1 and "
                             f"max_refinements = {self.max_refinements!r} >= 0")


class BorderedLinearSolver(Protocol):
    """What the systems (`newton.LinearSystem`, `fold_curve.FoldSystem`) ask of a bordered solver."""

    ksp: PETSc.KSP  # the solver's KSP (under its options prefix)
    counts: dict  # factor, solve (shared with the owning system)
    seconds: dict  # factor, solve: seconds

    def factor(self, cols: Sequence[PETSc.Vec], rows: Sequence[PETSc.Vec], D: np.ndarray) -> None:
        """Prepare solves with J's current values, border columns B, border rows C and D (k x k)."""

    def solve(self, f: PETSc.Vec, g: np.ndarray, transpose: bool = False) -> tuple[PETSc.Vec, np.ndarray]:
        """(x, y) solving M [x; y] = [f; g] (M^T if transpose); raises LinAlgError on failure."""

    def destroy(self) -> None:
        """Free the PETSc objects."""


def bordered_solver(settings: LinearSolverSettings, J: PETSc.Mat, k: int, prefix: str, tdim: int, counts: dict,
                    seconds: dict) -> BorderedLinearSolver:
    """The bordered solver of `settings.strategy` for J (updated in place by its owner) and k borders.

    Serial systems of at most DENSE_LIMIT field dofs are always solved densely (no KSP is built
    for them but an unused one, so that options under the prefix stay valid)."""
    dense = J.getComm().size == 1 and J.getSize()[0] <= DENSE_LIMIT
    kind = {"direct": DirectSolver, "bordering": BorderingSolver, "krylov": KrylovSolver}[settings.strategy]
    if dense:
        kind = DirectSolver
    solver = kind(J, k, prefix, tdim, counts, seconds, settings)
    if kind is DirectSolver or not settings.fallback:
        return solver
    direct = lambda: DirectSolver(J, k, prefix + "fallback_", tdim, counts, seconds, LinearSolverSettings())
    second = None if settings.preconditioner == "gamg" else \
        lambda: kind(J, k, prefix + "gamg_", tdim, counts, seconds, replace(settings, preconditioner="gamg"))
    return FallbackSolver(solver, direct, second, J)


class FallbackSolver:
    """An iterative bordered solver whose failed solves are done again by another solver of the same
    system: a direct factorisation where it fits in memory, else the same strategy preconditioned by
    GAMG instead of BoomerAMG (made at the first failure after each `factor`). The two AMG families
    fail at different places: on the granular gas deep in its spinodal (2D P1, f = 0.9, 12161
    dofs) GMRES with BoomerAMG broke down after 200 iterations where GAMG's converged in 195, and
    BoomerAMG's count grew with the unstable band (128 and 458 at 4417 dofs, f = 0.85 and 0.9;
    1232 at 7809 dofs, f = 0.9) where GAMG's stayed at 110-260 (measured). Never a silent wrong answer: the run
    goes on, each fallback logged and counted, or the error names both failures."""

    def __init__(self, primary, make_direct, make_second, J: PETSc.Mat):
        self.primary, self.J = primary, J
        self._make = {"direct": make_direct, "gamg": make_second}
        self.ksp, self.counts, self.seconds = primary.ksp, primary.counts, primary.seconds
        self._made: dict = {}  # name: solver
        self._current: set = set()  # the names factorised since the last factor
        self._system = None  # (cols, rows, D) of the last factor
        self._set_up_failure: np.linalg.LinAlgError | None = None  # the primary's, at the last factor

    def factor(self, cols, rows, D: np.ndarray) -> None:
        self._system = (list(cols), list(rows), np.array(D, dtype=float))
        self._current = set()
        try:
            self.primary.factor(cols, rows, D)
            self._set_up_failure = None
        except np.linalg.LinAlgError as error:  # the solves at this state fall back, as a failed solve does
            self._set_up_failure = error

    def solve(self, f: PETSc.Vec, g: np.ndarray, transpose: bool = False) -> tuple[PETSc.Vec, np.ndarray]:
        failure = self._set_up_failure
        if failure is None:
            try:
                return self.primary.solve(f, g, transpose)
            except np.linalg.LinAlgError as error:
                failure = error
        short = self._direct_does_not_fit()
        name = "direct" if short is None else "gamg"
        if self._make[name] is None:
            raise np.linalg.LinAlgError(f"{failure}; {short}") from None
        first = self.counts.get("fallbacks", 0) == 0
        self.counts["fallbacks"] = self.counts.get("fallbacks", 0) + 1
        if name == "gamg":
            self.counts["fallbacks_gamg"] = self.counts.get("fallbacks_gamg", 0) + 1
        how = "direct factorisation" if name == "direct" else f"GAMG instead ({short})"
        (log.warning if first else log.info)("iterative bordered solve failed (%s): solved by %s (fallback %d)",
                                             failure, how, self.counts["fallbacks"])
        if name not in self._made:
            self._made[name] = self._make[name]()
        solver = self._made[name]
        try:
            if name not in self._current:
                solver.factor(*self._system)
                self._current.add(name)
            return solver.solve(f, g, transpose)
        except np.linalg.LinAlgError as second:
            if name == "direct":
                raise
            raise np.linalg.LinAlgError(f"{failure}; with GAMG: {second}; {short}") from None

    def _direct_does_not_fit(self) -> str | None:
        """Why no direct factorisation can be made here (its memory), or None if it fits."""
        n = self.J.getSize()[0]
        need, have = resources.memory_on_this_node(n, self.J.getInfo()["nz_used"] / max(n, 1), self.J.getComm().tompi4py())
        if have is not None and need > have:
            return (f"a direct factorisation to fall back on would need an estimated {need / 1e9:.3g} GB, "
                    f"more than the {have / 1e9:.3g} GB available")
        return None

    def destroy(self) -> None:
        self.primary.destroy()
        for solver in self._made.values():
            solver.destroy()


def shift_invert_factorization(comm, tdim: int, n: int) -> str:
    """The factorisation of an eigen-analysis's shift-and-invert. On small serial 1D problems KLU: a
    solve of SLEPc's costs MUMPS a fixed overhead that dominates there (a 400-cell eigen-solve,
    nev = 12: 7.9 ms with MUMPS, 2.1 ms with KLU; a whole 1D run with its switched branches 11.0 s
    against 6.0 s). Beyond a few thousand dofs KLU's partial pivoting across the border's dense row
    fills the factor on cluster states (4000 cells: 0.12 s against MUMPS's 0.09 s; 20000: 4.8 s
    against 0.43 s)."""
    if comm.size == 1 and tdim == 1 and n <= KLU_LIMIT and PETSc.Sys.hasExternalPackage("suitesparse"):
        return "klu"
    return "mumps" if PETSc.Sys.hasExternalPackage("mumps") else "petsc"


def default_solver(comm, tdim: int) -> dict:
    """The direct solver chosen by structure: {'pc_factor_mat_solver_type': ..., 'pc_factor_mat_ordering_type': ...}.

    Every choice but the last pivots. MUMPS (with MUMPS_CONTROLS); KLU only without MUMPS, in
    serial 1D (see MUMPS_CONTROLS for why not before it); PETSc's own LU, which does not pivot,
    only without either.
    """
    if PETSc.Sys.hasExternalPackage("mumps"):
        return {"pc_factor_mat_solver_type": "mumps"}
    if comm.size == 1 and tdim <= 1 and PETSc.Sys.hasExternalPackage("suitesparse"):
        return {"pc_factor_mat_solver_type": "klu"}
    return {"pc_factor_mat_solver_type": "petsc", "pc_factor_mat_ordering_type": "nd"}


@contextlib.contextmanager
def _scoped_options(values: dict, override: bool = False):
    """Options set for the duration of a block and then removed (or restored): nothing stays in the
    database. Without `override`, names the user set are left alone (their value wins)."""
    options = PETSc.Options()
    saved = {}
    for name, value in values.items():
        present = options.hasName(name)
        if present and not override:
            continue
        saved[name] = options.getString(name) if present else None
        options.setValue(name, value)
    try:
        yield
    finally:
        for name, before in saved.items():
            if before is None:
                options.delValue(name)
            else:
                options.setValue(name, before)


def mumps_defaults(prefix: str, controls: dict):
    """A context in which MUMPS's `controls` ({"icntl": {number: value}, "cntl": {...}}) are options
    under `prefix` (a factor's own prefix, e.g. ``bif_eps_st_``), except where the user set them: for
    a KSP that SLEPc sets up inside its own calls, where no factor matrix can be reached between
    its creation and the analysis that reads them. Removed again on leaving."""
    return _scoped_options({f"{prefix}mat_mumps_{kind}_{number}": value
                            for kind, table in controls.items() for number, value in table.items()})


def _amg(settings: LinearSolverSettings) -> str:
    """J's preconditioner: the settings' choice, GAMG where PETSc has no hypre."""
    return "hypre" if settings.preconditioner == "hypre" and PETSc.Sys.hasExternalPackage("hypre") else "gamg"


def _count_iterations(counts: dict, ksp: PETSc.KSP) -> None:
    """counts["krylov_iterations"]: every Krylov iteration of an iterative strategy, so that a
    branch can report them per point (continuation's Point.krylov_iterations)."""
    counts["krylov_iterations"] = counts.get("krylov_iterations", 0) + ksp.getIterationNumber()


def _out_of_reach(iteration: int, norm: float, initial: float, target: float, limit: float) -> bool:
    """Whether a Krylov solve's mean rate so far (from `initial` to `norm` in `iteration` steps)
    would take it to `target` only after more than `limit` iterations in all."""
    rate = (norm / initial) ** (1.0 / iteration)
    return rate >= 1.0 or iteration + math.log(target / norm) / math.log(rate) > limit


class _ProjectedRateTest:
    """PETSc's default convergence test (zero initial guess: rtol relative to ||b||, atol, dtol),
    which also gives up once RATE_TEST_FROM iterations have shown a rate that would reach the
    tolerance only after RATE_TEST_MARGIN times max_it. An indefinite J deep in the unstable range
    left FGMRES + BoomerAMG near its first residual for all of max_it (1000 iterations, 36 s at 1e5
    unknowns, where the direct fallback takes 1.5 s)."""

    def __init__(self):
        self.gave_up = False
        self._target = self._initial = 0.0

    def __call__(self, ksp: PETSc.KSP, iteration: int, norm: float):
        reasons = PETSc.KSP.ConvergedReason
        rtol, atol, dtol, max_it = ksp.getTolerances()
        if iteration == 0:
            self.gave_up = False
            self._initial, self._target = norm, max(rtol * norm, atol)
        if not math.isfinite(norm):
            return reasons.DIVERGED_NANORINF
        if norm <= self._target:
            return reasons.CONVERGED_ATOL if norm <= atol else reasons.CONVERGED_RTOL
        if iteration > 0 and norm >= dtol * self._initial:
            return reasons.DIVERGED_DTOL
        if iteration >= RATE_TEST_FROM and _out_of_reach(iteration, norm, self._initial, self._target,
                                                         RATE_TEST_MARGIN * max_it):
            self.gave_up = True
            return reasons.DIVERGED_MAX_IT
        return reasons.ITERATING


def _reason(ksp: PETSc.KSP) -> str:
    test = ksp.getConvergenceTest()
    test = test[0] if isinstance(test, tuple) else test
    if isinstance(test, _ProjectedRateTest) and test.gave_up:
        return (f"given up after {ksp.getIterationNumber()} iterations: at the rate so far the tolerance is "
                f"out of reach of max_it = {ksp.getTolerances()[3]}")
    return f"KSP reason {ksp.getConvergedReason()} after {ksp.getIterationNumber()} iterations"


class DirectSolver:
    """M factorised whole by an LU that pivots (MUMPS with MUMPS_CONTROLS, KLU, PETSc), or densely
    by LAPACK for serial systems of at most DENSE_LIMIT field dofs.

    With `settings.reuse_factor` a `factor` call updates M's values but keeps the last
    factorisation, and solves run right-preconditioned GMRES on the current M with it, down to the
    relative residual of that factorisation's own last solve (at least REUSE_RTOL): along a branch
    M changes little from one Newton iterate and one point to the next, and a numeric
    factorisation costs many solves: on a 2D P2 quarter-disk of 94046 unknowns, some 20 on Debian's
    reference BLAS (0.76 s against 0.033 s), where it pays, but only some 7 on OpenBLAS (0.26 s
    against 0.035 s), where it does not (docs/engine.md). M is factorised afresh at the next
    `factor` once the solves since the last factorisation have taken more than
    `settings.reuse_budget` iterations beyond one each, and at once, inside the solve, when
    GMRES's rate cannot reach its tolerance within REUSE_MAX_ITERATIONS. Every decision follows
    iteration counts, never timings, so that a run repeats exactly. Newton still sees the exact
    Jacobian: only the linear solve is iterative. counts["factorisations"] counts the numeric
    factorisations, counts["reused_solves"] the solves done on an earlier M's; a factorisation
    made inside a solve counts as factor time."""

    def __init__(self, J: PETSc.Mat, k: int, prefix: str, tdim: int, counts: dict, seconds: dict,
                 settings: LinearSolverSettings = LinearSolverSettings()):
        self.J, self.k, self.prefix, self.settings = J, k, prefix, settings
        self.counts, self.seconds = counts, seconds
        comm = J.getComm()
        self.dense = comm.size == 1 and J.getSize()[0] <= DENSE_LIMIT
        self.ksp = PETSc.KSP().create(comm)
        self.ksp.setOptionsPrefix(prefix)
        self.ksp.setType("preonly")
        pc = self.ksp.getPC()
        pc.setType("lu")
        choice = default_solver(comm.tompi4py(), tdim)
        pc.setFactorSolverType(choice["pc_factor_mat_solver_type"])
        if "pc_factor_mat_ordering_type" in choice:
            pc.setFactorOrdering(choice["pc_factor_mat_ordering_type"])
        self.ksp.setFromOptions()
        self.reuse = settings.reuse_factor and not self.dense
        self._gmres = None  # reuse: GMRES on the current M, preconditioned by self.ksp's factorisation
        if self.reuse:
            self._gmres = PETSc.KSP().create(comm)
            self._gmres.setOptionsPrefix(prefix + "reuse_")
            self._gmres.setType("gmres")
            self._gmres.setPC(pc)
            self._gmres.setPCSide(PETSc.PC.Side.RIGHT)
            self._gmres.setNormType(PETSc.KSP.NormType.UNPRECONDITIONED)
            self._gmres.setTolerances(max_it=REUSE_MAX_ITERATIONS)  # the tolerance is `_reuse_test`'s
            self._gmres.setConvergenceTest(self._reuse_test)
            self._gmres.setFromOptions()
        self.matrix: BorderedMatrix | None = None  # created at the first factorisation: some systems never solve
        self._M = self._rhs = self._out = None
        self._failed = False
        self._workspace: int | None = None  # ICNTL(14) after a workspace retry (this solver's only)
        self._configured = False  # the factor matrix has its controls (False again after a reset)
        self._factorised = False  # reuse: a factorisation exists to be reused
        self._stale = False  # reuse: the factorisation is of an earlier M
        self._extra_iterations = 0  # reuse: GMRES iterations beyond one per solve since the last factorisation
        self._floor = REUSE_RTOL  # reuse: the relative residual of the fresh factorisation's last solve
        self._initial_norm = 0.0  # reuse: the residual norm GMRES started from

    def _set_up(self) -> None:
        """ksp.setUp(), with MUMPS_CONTROLS (and a retry's workspace) on a new factor matrix.

        PETSc 3.18 reads the options under the prefix when the factor is created
        (setFactorSetUpSolverType after setFromOptions) and again at the analysis; a control
        set on the factor in between is kept where no option names it, so only those the
        user did not give are set. ICNTL(7) set on the
        factor is dropped at the analysis (measured: INFOG(7) = 2, MUMPS's own choice), so it
        is a scoped option. A numeric refactorisation keeps the factor and its controls."""
        pc = self.ksp.getPC()
        if self._configured or pc.getType() != "lu" or pc.getFactorSolverType() != "mumps":
            self.ksp.setUp()
            return
        options = PETSc.Options()
        given = lambda kind, number: options.hasName(f"{self.prefix}mat_mumps_{kind}_{number}")
        with _scoped_options({f"{self.prefix}mat_mumps_icntl_7": MUMPS_CONTROLS["icntl"][7]}):
            self.ksp.setFromOptions()
            pc.setFactorSetUpSolverType()
            factor = pc.getFactorMatrix()
            for kind, set_control in (("icntl", factor.setMumpsIcntl), ("cntl", factor.setMumpsCntl)):
                for number, value in MUMPS_CONTROLS[kind].items():
                    if not given(kind, number):
                        set_control(number, value)
            # a retry's workspace beats a user's ICNTL(14), read again at the analysis: that is what failed
            retry = {} if self._workspace is None else {f"{self.prefix}mat_mumps_icntl_14": self._workspace}
            with _scoped_options(retry, override=True):
                self.ksp.setUp()
        self._configured = True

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
            if self._failed:
                # PETSc's MUMPS interface skips every numeric factorisation after a failed one (its
                # MatFactorNumeric returns at once while INFOG(1) < 0), so that one singular matrix
                # (a branch point's location landing on a multiple zero eigenvalue) failed every
                # later solve: start afresh
                self.ksp.reset()
                self._failed = False
                self._configured = False
                self._factorised = False
            self.ksp.setOperators(self.matrix.update(self.J, cols, rows, D))
            if self.reuse:
                self._gmres.setOperators(self.matrix.mat)
            if self.reuse and self._factorised and self._extra_iterations <= self.settings.reuse_budget:
                self._stale = True
            else:
                self._factorise()
        self.counts["factor"] += 1
        self.seconds["factor"] += time.perf_counter() - started

    def _factorise(self) -> float:
        """The numeric factorisation of M's current values (with reuse: kept for later M's); its seconds."""
        started = time.perf_counter()
        self.ksp.getPC().setReusePreconditioner(False)
        try:
            self._set_up()
        except PETSc.Error as error:
            self._failed = True
            raise np.linalg.LinAlgError(f"factorisation of the bordered matrix failed (PETSc error {error.ierr})") from None
        self.counts["factorisations"] = self.counts.get("factorisations", 0) + 1
        if self.reuse:
            self.ksp.getPC().setReusePreconditioner(True)
            self._factorised, self._stale, self._extra_iterations = True, False, 0
        return time.perf_counter() - started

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
            reason = 0
            if self._stale and not self._reused_solve(transpose):
                factorising = self._factorise()
                self.seconds["factor"] += factorising
                started += factorising
            if not self._stale:
                for _ in range(WORKSPACE_RETRIES + 1):
                    (self.ksp.solveTranspose if transpose else self.ksp.solve)(self._rhs, self._out)
                    reason = self.ksp.getConvergedReason()
                    if reason >= 0 or not self._more_workspace():
                        break
                if self.reuse and reason >= 0:
                    self._floor = max(REUSE_RTOL, self._relative_residual(transpose))
            if reason < 0:
                self._failed = True
                raise np.linalg.LinAlgError(f"bordered solve failed (KSP reason {reason})")
            y = self.matrix.split(self._out, x)
        self.counts["solve"] += 1
        self.seconds["solve"] += time.perf_counter() - started
        return x, y

    def _reuse_test(self, ksp: PETSc.KSP, iteration: int, norm: float):
        """GMRES's test on a reused factorisation: converged at the fresh factorisation's relative
        residual; given up as soon as the rate so far cannot reach it in REUSE_MAX_ITERATIONS (where
        M has moved too far from the factorised one, a new factorisation is cheaper than waiting)."""
        reasons = PETSc.KSP.ConvergedReason
        if iteration == 0:
            self._initial_norm = norm
            return reasons.CONVERGED_ATOL if norm == 0 else reasons.ITERATING
        target = self._floor * self._initial_norm
        if norm <= target:
            return reasons.CONVERGED_RTOL
        # the KSP's max_it stops it at REUSE_MAX_ITERATIONS
        if iteration >= 2 and _out_of_reach(iteration, norm, self._initial_norm, target, REUSE_MAX_ITERATIONS):
            return reasons.DIVERGED_MAX_IT
        return reasons.ITERATING

    def _reused_solve(self, transpose: bool) -> bool:
        """GMRES on M (M^T) with the stale factorisation to the fresh one's residual; False if it
        did not converge (then nothing is counted as reused but its iterations)."""
        (self._gmres.solveTranspose if transpose else self._gmres.solve)(self._rhs, self._out)
        _count_iterations(self.counts, self._gmres)
        if self._gmres.getConvergedReason() < 0:
            log.debug("GMRES on a reused factorisation: %s; factorising afresh", _reason(self._gmres))
            return False
        self.counts["reused_solves"] = self.counts.get("reused_solves", 0) + 1
        self._extra_iterations += max(self._gmres.getIterationNumber() - 1, 0)
        return True

    def _relative_residual(self, transpose: bool) -> float:
        """||rhs - M out|| / ||rhs|| (M^T if transpose)."""
        r = self._rhs.duplicate()
        (self.matrix.mat.multTranspose if transpose else self.matrix.mat.mult)(self._out, r)
        r.aypx(-1.0, self._rhs)
        size = self._rhs.norm()
        relative = r.norm() / size if size > 0 else 0.0
        r.destroy()
        return relative

    def _more_workspace(self) -> bool:
        """After a failed factorisation: if MUMPS ran out of workspace (INFOG(1) = -8 or -9: its
        estimate from the analysis fell short once pivoting delayed rows of the border's zero
        block), double ICNTL(14) for this solver and factorise again from the analysis on; True if it did."""
        pc = self.ksp.getPC()
        if pc.getType() != "lu" or pc.getFactorSolverType() != "mumps":
            return False
        factor = pc.getFactorMatrix()
        code = factor.getMumpsInfog(1)
        if code not in (-8, -9):
            return False
        workspace = 2 * max(factor.getMumpsIcntl(14), 20)
        self._refuse_beyond_memory(code, workspace, factor.getMumpsInfog(16))
        self._workspace = workspace
        log.info("MUMPS workspace too small (INFOG(1) = %d): ICNTL(14) -> %d, factorising again", code, self._workspace)
        self.counts["workspace_retries"] = self.counts.get("workspace_retries", 0) + 1
        pc.reset()
        self._configured = False
        self.ksp.setOperators(self.matrix.mat)
        self._set_up()
        return True

    def _refuse_beyond_memory(self, code: int, workspace: int, estimate_mb: int) -> None:
        """Raise LinAlgError, naming the need, where a factorisation with `workspace` (ICNTL(14))
        would not fit in this node's available memory. INFOG(16), the analysis's estimate of the
        largest rank's in-core factorisation, scaled by the whole new relaxation, bounds it from
        above. Each doubling multiplies the workspace: on the 1e6-unknown half-disk the third
        (ICNTL(14) = 800) took a rank past 12 GB and the kernel killed the run, with all it had
        computed. Decided on every rank alike (the smallest available memory of the ranks)."""
        comm = self.J.getComm().tompi4py()
        need = estimate_mb * 1e6 * (1 + workspace / 100.0) * resources.ranks_here(comm)
        have = resources.available_bytes()
        have = comm.allreduce(math.inf if have is None else have, op=MPI.MIN)
        if need > have:
            self._failed = True
            raise np.linalg.LinAlgError(
                f"MUMPS ran out of workspace (INFOG(1) = {code}), and a factorisation with ICNTL(14) = {workspace} "
                f"would need up to {need / 1e9:.3g} GB on this node, which has {have / 1e9:.3g} GB available")

    def destroy(self) -> None:
        self.ksp.destroy()
        if self._gmres is not None:
            self._gmres.destroy()
        if self.matrix is not None:
            self.matrix.destroy()
            for vec in (self._rhs, self._out):
                vec.destroy()


class _Refined:
    """Iterative refinement on the whole bordered residual, shared by the iterative strategies:
    `_correction(r, r_g, transpose)` is the approximate inverse, `_residual` the exact one."""

    def __init__(self, J: PETSc.Mat, k: int, prefix: str, tdim: int, counts: dict, seconds: dict,
                 settings: LinearSolverSettings = LinearSolverSettings()):
        self.J, self.k, self.prefix, self.settings = J, k, prefix, settings
        self.cols, self.rows = [], []
        self.counts, self.seconds = counts, seconds

    def _refine(self, f: PETSc.Vec, g: np.ndarray, transpose: bool) -> tuple[PETSc.Vec, np.ndarray]:
        started = time.perf_counter()
        g = np.asarray(g, dtype=float)
        size = np.sqrt(f.norm() ** 2 + g @ g)
        # the round-off floor's factors (below): in the field's rows, the max-norms of the border
        # columns B; in the border's, the largest 1-norm of the border rows C, and D's entries
        B, C = (self.rows, self.cols) if transpose else (self.cols, self.rows)
        B_factor = sum(vec.norm(PETSc.NormType.INFINITY) for vec in B)
        C_factor = max((vec.norm(PETSc.NormType.NORM_1) for vec in C), default=0.0)
        D_factor = float(np.abs(self.D).sum())
        floor = 100 * np.finfo(float).eps
        x, y = self._correction(f, g, transpose)
        steps, history = 0, []
        while True:
            r, r_g = self._residual(x, y, f, g, transpose)
            relative = np.sqrt(r.norm() ** 2 + r_g @ r_g) / size if size > 0 else 0.0
            history.append(relative)
            # The residual's own round-off bounds what any solver can show: entry by entry about
            # eps (|J| |x| + |B| |y|) in the field's rows and eps (|C| |x| + |D| |y|) in the
            # border's (its dots summed pairwise, `_dots`), whatever the right-hand side (a
            # tangent's f is zero). Compared entry by entry, in the max-norm: in the 2-norm the
            # round-off of 1e6 entries adds up to some 1e3 times one entry's, beyond rtol at the
            # unknowns the iterative solvers are for.
            x_size, y_size = x.norm(PETSc.NormType.INFINITY), float(np.max(np.abs(y), initial=0.0))
            at_floor = r.norm(PETSc.NormType.INFINITY) <= floor * (self._J_norms[transpose] * x_size + B_factor * y_size) \
                and float(np.max(np.abs(r_g), initial=0.0)) <= floor * (C_factor * x_size + D_factor * y_size)
            if relative <= self.settings.rtol or at_floor:
                r.destroy()
                break
            if not np.isfinite(relative) or steps >= self.settings.max_refinements or (
                    steps >= 2 and relative > 0.5 * history[-2]):
                r.destroy()
                x.destroy()
                raise np.linalg.LinAlgError(
                    f"{self.name} bordered solve did not reach rtol = {self.settings.rtol:g}: relative residual "
                    f"{', '.join(f'{h:.2g}' for h in history)} after {steps} refinement step(s)")
            dx, dy = self._correction(r, r_g, transpose)
            x.axpy(1.0, dx)
            y = y + dy
            r.destroy()
            dx.destroy()
            steps += 1
        self.counts["solve"] += 1
        self.counts["refinements"] = self.counts.get("refinements", 0) + steps
        self.seconds["solve"] += time.perf_counter() - started
        return x, y

    def _residual(self, x, y, f, g, transpose):
        """([f; g] - M [x; y]) (M^T if transpose), with J and the stored borders."""
        B, C = (self.rows, self.cols) if transpose else (self.cols, self.rows)
        D = self.D.T if transpose else self.D
        r = f.copy()
        Jx = f.duplicate()
        (self.J.multTranspose if transpose else self.J.mult)(x, Jx)
        r.axpy(-1.0, Jx)
        Jx.destroy()
        for j, col in enumerate(B):
            r.axpy(-y[j], col)
        r_g = g - _dots(x, C) - D @ y
        return r, r_g

    def _keep_borders(self, cols, rows, D) -> None:
        for vec in (*self.cols, *self.rows):
            vec.destroy()
        self._J_norms = {False: self.J.norm(PETSc.NormType.INFINITY), True: self.J.norm(PETSc.NormType.NORM_1)}
        self.cols = [col.copy() for col in cols]
        self.rows = [row.copy() for row in rows]
        self.D = np.array(D, dtype=float).reshape(self.k, self.k)

    def _configure_ksp(self, ksp: PETSc.KSP, settings: LinearSolverSettings) -> None:
        ksp.setTolerances(rtol=settings.inner_rtol, atol=0.0, max_it=settings.max_iterations)


class _ShiftedJ:
    """The shell operator Jw = J + B W C^T (or its transpose) of `BorderingSolver`."""

    def __init__(self, solver: "BorderingSolver", transpose: bool):
        self.solver, self.transpose = solver, transpose

    def mult(self, mat, x, out):
        s = self.solver
        B, C = (s.rows, s.cols) if self.transpose else (s.cols, s.rows)
        (s.J.multTranspose if self.transpose else s.J.mult)(x, out)
        for w, col, row in zip(s.W, B, C):
            if w:
                out.axpy(w * row.dot(x), col)

    def multTranspose(self, mat, x, out):
        _ShiftedJ(self.solver, not self.transpose).mult(mat, x, out)


class BorderingSolver(_Refined):
    """Block elimination with a KSP on J + B W C^T (operator) and J (preconditioner), refined on
    the whole bordered residual (see the module's doc)."""

    name = "bordering"

    def __init__(self, J: PETSc.Mat, k: int, prefix: str, tdim: int, counts: dict, seconds: dict,
                 settings: LinearSolverSettings = LinearSolverSettings()):
        super().__init__(J, k, prefix, tdim, counts, seconds, settings)
        comm = self.J.getComm()
        self.ksp = self._make_ksp()
        self._ksp_T = self._shell_T = self._P_T = None
        self._shell = PETSc.Mat().createPython(self.J.getSizes(), _ShiftedJ(self, False), comm=comm)
        self._shell.setUp()
        self.W = np.zeros(k)
        self._Z = {}
        self._P: PETSc.Mat | None = None  # J + shift ||J|| I, the preconditioner's matrix

    def _make_ksp(self) -> PETSc.KSP:
        ksp = PETSc.KSP().create(self.J.getComm())
        ksp.setOptionsPrefix(self.prefix)
        ksp.setType("gmres")
        ksp.setGMRESRestart(100)
        # right preconditioning, so that the test is on the true residual: a preconditioner built
        # from the singular J leaves a left-preconditioned residual small where the true one is not
        ksp.setPCSide(PETSc.PC.Side.RIGHT)
        ksp.getPC().setType(_amg(self.settings))
        self._configure_ksp(ksp, self.settings)
        ksp.setConvergenceTest(_ProjectedRateTest())
        ksp.setFromOptions()
        return ksp

    def factor(self, cols, rows, D: np.ndarray) -> None:
        started = time.perf_counter()
        self._keep_borders(cols, rows, D)
        if self._P_T is not None:
            self._P_T.destroy()
            self._P_T = None
        scale = self._J_norms[False]
        self.W = np.array([scale / (c.norm() * r.norm()) if c.norm() > 0 and r.norm() > 0 else 0.0
                           for c, r in zip(self.cols, self.rows)])
        if self._P is None:
            self._P = self.J.duplicate(copy=True)
        else:
            self.J.copy(self._P, structure=PETSc.Mat.Structure.SAME_NONZERO_PATTERN)
        self._P.shift(self.settings.shift * scale)
        self.ksp.setOperators(self._shell, self._P)
        try:
            self.ksp.setUp()
        except PETSc.Error as error:
            raise np.linalg.LinAlgError(f"bordering: preconditioner set-up failed (PETSc error {error.ierr})") from None
        for Z in self._Z.values():
            for vec in Z[0]:
                vec.destroy()
        self._Z = {}
        self.counts["factor"] += 1
        self.seconds["factor"] += time.perf_counter() - started

    def _transposed_ksp(self) -> PETSc.KSP:
        """A KSP on Jw^T with P^T assembled: PETSc's transposed application of hypre broke down
        (KSP reason -5 after one iteration). Built at the first transposed solve after a factor."""
        if self._ksp_T is None:
            self._ksp_T = self._make_ksp()
            self._shell_T = PETSc.Mat().createPython(self.J.getSizes(), _ShiftedJ(self, True), comm=self.J.getComm())
            self._shell_T.setUp()
        if self._P_T is None:
            self._P_T = self._P.transpose(PETSc.Mat())  # without a target petsc4py transposes in place
            self._ksp_T.setOperators(self._shell_T, self._P_T)
            self._ksp_T.setUp()
        return self._ksp_T

    def _solve_shifted(self, rhs: PETSc.Vec, transpose: bool) -> PETSc.Vec:
        out = rhs.duplicate()
        ksp = self._transposed_ksp() if transpose else self.ksp
        ksp.solve(rhs, out)
        _count_iterations(self.counts, ksp)
        if ksp.getConvergedReason() < 0:
            out.destroy()
            raise np.linalg.LinAlgError(f"bordering: the solve with J + B W C^T failed ({_reason(ksp)})")
        out.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        return out

    def _schur(self, transpose: bool):
        """(Z, S) of the elimination (for M or M^T), computed at the first solve that needs them."""
        if transpose not in self._Z:
            B, C = (self.rows, self.cols) if transpose else (self.cols, self.rows)
            D = self.D.T if transpose else self.D
            Y = [self._solve_shifted(col, transpose) for col in B]
            mix = np.eye(self.k) + self.W[:, None] * D  # I + W D
            Z = []
            for j in range(self.k):
                z = Y[0].duplicate()
                z.set(0.0)
                for i, vec in enumerate(Y):
                    z.axpy(mix[i, j], vec)
                Z.append(z)
            for vec in Y:
                vec.destroy()
            S = D - np.array([[row.dot(z) for z in Z] for row in C])
            self._Z[transpose] = (Z, S)
        return self._Z[transpose]

    def _correction(self, f, g, transpose):
        B, C = (self.rows, self.cols) if transpose else (self.cols, self.rows)
        Z, S = self._schur(transpose)
        rhs = f.copy()
        for w, col, value in zip(self.W, B, g):
            if w:
                rhs.axpy(w * value, col)
        q = self._solve_shifted(rhs, transpose)
        rhs.destroy()
        try:
            y = np.linalg.solve(S, g - np.array([row.dot(q) for row in C]))
        except np.linalg.LinAlgError as error:
            q.destroy()
            raise np.linalg.LinAlgError(f"bordering: singular Schur complement ({error})") from None
        for j, z in enumerate(Z):
            q.axpy(-y[j], z)
        q.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        return q, y

    def solve(self, f: PETSc.Vec, g: np.ndarray, transpose: bool = False) -> tuple[PETSc.Vec, np.ndarray]:
        return self._refine(f, g, transpose)

    def destroy(self) -> None:
        for obj in (self.ksp, self._shell, self._P, self._ksp_T, self._shell_T, self._P_T):
            if obj is not None:
                obj.destroy()
        for Z, _ in self._Z.values():
            for vec in Z:
                vec.destroy()
        for vec in (*self.cols, *self.rows):
            vec.destroy()


def _dots(vec: PETSc.Vec, others) -> np.ndarray:
    """[vec . other for other in others] in one reduction (petsc4py 3.18 has no Vec.mDot), each
    rank's part summed pairwise. A BLAS dot (PETSc's VecDot) sums in a few running accumulators:
    on the homogeneous branch, where a tangent and the arclength row are uniform fields, it was
    off by 2500 u at 2.5e5 unknowns and 1e4 u at 1e6 (pairwise: under 10 u), above the refinement's
    round-off floor, so that tangents could not be refined to it."""
    mine = vec.getArray(readonly=True)
    local = np.array([np.sum(mine * other.getArray(readonly=True)[: mine.size]) for other in others], dtype=float)
    comm = vec.getComm().tompi4py()
    return comm.allreduce(local) if comm.size > 1 else local


class _BorderedOperator:
    """M = [[J, B], [C^T, D]] (or M^T) on the bordered layout, a shell: J's product, k axpys and one
    reduction. M is never assembled, which would be a second copy of J."""

    def __init__(self, solver: "KrylovSolver", transpose: bool):
        self.solver, self.transpose = solver, transpose
        self.field, self.product = solver.J.createVecs()

    def mult(self, mat, x, out):
        s = self.solver
        B, C, D = s.blocks(self.transpose)
        y = s.layout.unpack(x, self.field)
        (s._J_T if self.transpose else s.J).mult(self.field, self.product)
        if s.k:
            self.product.maxpy(y, B)
        s.layout.join(self.product, _dots(self.field, C) + D @ y, out)

    def release(self):  # not `destroy`: petsc4py calls a shell context's destroy(mat) itself
        self.field.destroy()
        self.product.destroy()


class _BlockElimination:
    """[P B; C^T D]^{-1} (or of its transpose) with P^{-1} one application of the field's
    preconditioner: q = P^{-1} r_u, y = S^{-1}(r_g - C^T q), x = q - Z y, where Z = P^{-1} B and
    S = D - C^T Z are made at set-up by k applications of P. One application of P per iteration,
    and exact where P = J: then FGMRES on M converges in one iteration."""

    def __init__(self, solver: "KrylovSolver", transpose: bool):
        self.solver, self.transpose = solver, transpose
        self.field_pc = PETSc.PC().create(solver.J.getComm())
        self.field_pc.setOptionsPrefix(solver.prefix + "field_")
        self.field_pc.setType(_amg(solver.settings))
        self.field_pc.setFromOptions()
        self.field, self.q = solver.J.createVecs()
        self.Z: list[PETSc.Vec] = []
        self.S_inverse = np.zeros((solver.k, solver.k))

    def set_up(self, J: PETSc.Mat) -> None:
        """P built from J (J^T for the transposed side), then Z and S."""
        s = self.solver
        B, C, D = s.blocks(self.transpose)
        self.field_pc.setOperators(J, J)
        self.field_pc.setUp()
        for vec in self.Z:
            vec.destroy()
        self.Z = []
        for col in B:
            z = self.q.duplicate()
            # a V-cycle saved per set-up where a column vanishes (dF/df: f enters G alone)
            if col.norm(PETSc.NormType.INFINITY) > 0:
                self.field_pc.apply(col, z)
            else:
                z.set(0.0)
            self.Z.append(z)
        S = np.array(D, dtype=float) - np.array([_dots(row, self.Z) for row in C]).reshape(s.k, s.k)
        try:
            self.S_inverse = np.linalg.inv(S)
        except np.linalg.LinAlgError as error:
            raise np.linalg.LinAlgError(f"krylov: singular Schur complement of the preconditioner ({error})") from None

    def apply(self, pc, r, out):
        s = self.solver
        _, C, _ = s.blocks(self.transpose)
        g = s.layout.unpack(r, self.field)
        self.field_pc.apply(self.field, self.q)
        y = self.S_inverse @ (g - _dots(self.q, C))
        if s.k:
            self.q.maxpy(-y, self.Z)
        s.layout.join(self.q, y, out)

    def release(self):
        for obj in (self.field_pc, self.field, self.q, *self.Z):
            obj.destroy()


class KrylovSolver(_Refined):
    """FGMRES on the whole bordered operator M (a shell), preconditioned by block elimination with
    hypre BoomerAMG (P) on J: [P B; C^T D]^{-1} applied exactly (see `_BlockElimination`); refined
    on M's true residual. The transposed system gets its own P, built from J^T assembled (PETSc's
    transposed application of hypre broke down)."""

    name = "krylov"

    def __init__(self, J: PETSc.Mat, k: int, prefix: str, tdim: int, counts: dict, seconds: dict,
                 settings: LinearSolverSettings = LinearSolverSettings()):
        super().__init__(J, k, prefix, tdim, counts, seconds, settings)
        self.layout = BorderedLayout(J, k)
        self._sides: dict = {}  # transpose: (KSP, shell Mat, its operator, the preconditioner), built at first use
        self._set_up: set = set()  # the sides set up since the last factor
        self._J_T: PETSc.Mat | None = None
        self.ksp = self._side(False)[0]

    def blocks(self, transpose: bool):
        """(B, C, D) of M, or of M^T."""
        return (self.rows, self.cols, self.D.T) if transpose else (self.cols, self.rows, self.D)

    def _side(self, transpose: bool):
        if transpose not in self._sides:
            comm = self.J.getComm()
            operator, elimination = _BorderedOperator(self, transpose), _BlockElimination(self, transpose)
            M = PETSc.Mat().createPython((self.layout.sizes(), self.layout.sizes()), operator, comm=comm)
            M.setUp()
            ksp = PETSc.KSP().create(comm)
            ksp.setOptionsPrefix(self.prefix)
            ksp.setType("fgmres")
            ksp.setGMRESRestart(100)
            # right preconditioning (FGMRES's only side, set for a -ksp_type gmres too): the test is
            # then on M's true residual, not on the preconditioned one
            ksp.setPCSide(PETSc.PC.Side.RIGHT)
            self._configure_ksp(ksp, self.settings)
            ksp.getPC().setType(PETSc.PC.Type.PYTHON)
            ksp.getPC().setPythonContext(elimination)
            ksp.setConvergenceTest(_ProjectedRateTest())
            ksp.setFromOptions()
            ksp.setOperators(M)
            self._sides[transpose] = (ksp, M, operator, elimination)
        return self._sides[transpose]

    def factor(self, cols, rows, D: np.ndarray) -> None:
        started = time.perf_counter()
        self._keep_borders(cols, rows, D)
        self._set_up = set()
        self._prepare(False)
        self.counts["factor"] += 1
        self.seconds["factor"] += time.perf_counter() - started

    def _prepare(self, transpose: bool) -> PETSc.KSP:
        """The side's KSP, its preconditioner set up at the current J and borders."""
        ksp, _, _, elimination = self._side(transpose)
        if transpose not in self._set_up:
            started = time.perf_counter()
            if transpose:
                # also the operator's product (an AIJ product is faster than a transposed one); petsc4py
                # transposes in place without a target, and reuses a target's structure
                self._J_T = self.J.transpose(PETSc.Mat() if self._J_T is None else self._J_T)
            try:
                elimination.set_up(self._J_T if transpose else self.J)
            except PETSc.Error as error:
                raise np.linalg.LinAlgError(f"krylov: preconditioner set-up failed (PETSc error {error.ierr})") from None
            self._set_up.add(transpose)
            if transpose:  # the forward side's set-up is timed by `factor`
                self.seconds["factor"] += time.perf_counter() - started
        return ksp

    def _correction(self, f, g, transpose):
        ksp = self._prepare(transpose)
        rhs, out = self.layout.vector(), self.layout.vector()
        self.layout.join(f, g, rhs)
        try:
            ksp.solve(rhs, out)
        except PETSc.Error as error:  # raised in the shells' callbacks
            out.destroy()
            raise np.linalg.LinAlgError(f"krylov: the bordered solve failed (PETSc error {error.ierr})") from None
        finally:
            rhs.destroy()
            _count_iterations(self.counts, ksp)
        if ksp.getConvergedReason() < 0:
            out.destroy()
            raise np.linalg.LinAlgError(f"krylov: the bordered solve failed ({_reason(ksp)})")
        x = f.duplicate()
        y = self.layout.split(out, x)
        out.destroy()
        return x, y

    def solve(self, f: PETSc.Vec, g: np.ndarray, transpose: bool = False) -> tuple[PETSc.Vec, np.ndarray]:
        return self._refine(f, g, transpose)

    def destroy(self) -> None:
        for ksp, M, operator, elimination in self._sides.values():
            ksp.destroy()
            M.destroy()
            operator.release()
            elimination.release()
        if self._J_T is not None:
            self._J_T.destroy()
        for vec in (*self.cols, *self.rows):
            vec.destroy()
