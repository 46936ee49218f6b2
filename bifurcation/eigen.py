"""Linear stability of steady states: the eigenvalues of the bordered Jacobian nearest a target.

For F(u, s; p) = 0 with constraints G(u, s; p) = 0 and a positive mass form M (the problem's
`mass`, the time-derivative term of M du/dt = -F), the growth rates lambda solve

    -[ J    F_s ] [v]            [ M  0 ] [v]
     [ G_u  G_s ] [y] = lambda   [ 0  0 ] [y]

so the perturbations keep the constraints (for a mass constraint: mass-conserving modes) and the
scalar unknowns follow them. lambda > 0 is growth: the state is unstable. The right matrix is
singular (no mass on the scalar rows, none on Dirichlet rows); those directions are infinite
eigenvalues, which the shift-and-invert transformation around a finite target sends to zero,
where they are never selected. The eigenproblem is a SLEPc EPS (generalized non-Hermitian,
Krylov-Schur, shift-and-invert) under the options prefix `bif_eps_`, created once and reused at
every point; each solve starts from the previous point's eigenvectors. Shift-and-invert solves
with the bordered matrix A - target B through the solver seam (`StabilitySettings.linear_solver`,
`bifurcation.linear_solvers`): the default `direct` factorises it whole (KLU or MUMPS, see
`linear_solvers.shift_invert_factorization`); an iterative strategy (`bordering`, `krylov`) applies
that strategy's bordered solver, with its fallback to a direct one, as SLEPc's preconditioner of a
preonly KSP, so that no factorisation is made (the count is then the window's, never the inertia's,
which needs a symmetric factorisation). The operators are assembled here at the analysed state:
the corrector's last J is one Newton step away from the point it accepts.

Where the eigenvalues cross zero does not depend on which positive mass is used, nor on the
unknown in which the problem is written; the rates (lambda away from zero) do.

`n_unstable`, the number of eigenvalues with Re lambda > 0, is counted in one of two ways:

* `inertia` (exact): where J is symmetric and the border columns span the same space as the
  constraint rows (a homogeneous state, in a formulation that keeps the field block
  self-adjoint), the problem is a symmetric eigenproblem on the constrained subspace
  {G_u v = 0} with a positive mass, and by Sylvester's law of inertia the number of growing
  modes is the number of negative eigenvalues of the constrained J, which is the number of
  negative pivots of K = [[J, G_u^T], [G_u, 0]] minus the number of constraints. MUMPS's
  symmetric indefinite factorisation (LDL^T) gives it;
* `window` otherwise: the computed eigenvalues with Re lambda > 0. They are the `nev` nearest the
  target, and nev is doubled (up to `max_nev`) while all of them are unstable. An unstable
  eigenvalue farther from the target than every computed one is not seen, so this count is the
  number of unstable eigenvalues within the window (`window`, the largest computed
  |lambda - target|); it is exact for crossings near zero, which is what branch points are.

Resolution floor. A computed eigenvalue near zero is known only to within what the arithmetic
resolves, and below that its sign means nothing: such eigenvalues are `marginal`, counted
neither as unstable nor as stable (`Stability.n_marginal`, `marginal`, `floor`). The floor is a
first-order a-posteriori bound on the error of each computed pair (lambda, x), ||x|| = 1, with
y its left eigenvector (A^T y = lambda B^T y):

    floor_i = kappa_i (||r_i|| + eps || |A| |x| + |lambda| |B| |x| ||),
    kappa_i = ||y|| / |y^T B x|,    r_i = A x - lambda B x (computed explicitly).

(lambda, x) is an exact eigenpair of (A - r x^T, B), and a perturbation E of A moves a simple
eigenvalue by y^T E x / (y^T B x) to first order: the residual term is the error that remains
after the Krylov iteration (whether it started warm or not), the eps term the one that no solve
can remove, the rounding of A's entries (assembly) and of the residual itself (componentwise,
|A| the matrix of |entries|). kappa_i is the eigenvalue's condition number in the units of
lambda: for a symmetric pencil y = x and kappa = 1/(x^T B x), so the floor is about eps times
the largest eigenvalue of the pencil; the non-normality of inhomogeneous states (their scaled
rows) enters through y. Not the condition number of the factorised matrix: shift-and-invert
around a near-singular A errs mostly along the eigenvector itself, which harms neither x nor
lambda (the classical argument for inverse iteration); what it leaves shows in r.

The left vectors are one step of inverse iteration with the transpose of shift-and-invert's
factorisation, y ~ (A - target B)^{-T} B^T x, made dual to the right vectors (y_i^T B x_j = 0 for
i != j) among the `candidates`: the pair nearest the target and every pair within
CANDIDATES x window of it. For those the step converges at once (the contamination by the other
left vectors is of relative size |lambda_i / lambda_j|); the others lie so far from zero (over
1e-4 of the window, where floors are ~1e-13 against windows of order one) that only a condition
number some 1e9 times the candidates' would make them marginal, and get no left vector.
`Stability.floor` is the largest floor_i of the candidates, and every computed eigenvalue with
|Re lambda| <= max(floor, zero_tolerance x window) is marginal. The cost, a few products and one
transposed solve per candidate and |A| refreshed: 48 ms per solve instead of 37 ms on a two-front
state of 800 P1 cells (KLU), 2.17 s instead of 1.90 s on a 17473-dof P2 rectangle (MUMPS).

With the inertia count, a pivot count near zero is only as exact as the factorisation: it cannot
tell a 1e-14 eigenvalue's sign either. Where the eigen-solve finds marginal eigenvalues the
count is taken by Sylvester's law at the shifted matrix [[J + floor M, G_u^T], [G_u, 0]]: its
negative pivots minus the constraints count the eigenvalues above the floor (one more
factorisation, only at such points); n_marginal is the computed eigenvalues within the floor.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np
import ufl
from petsc4py import PETSc
from slepc4py import SLEPc

from bifurcation import _compat
from bifurcation.bordered import BorderedMatrix
from bifurcation.errors import ConvergenceError, InputError
from bifurcation.linear_solvers import (INERTIA_MUMPS, SHIFT_INVERT_MUMPS, LinearSolverSettings, bordered_solver,
                                        mumps_defaults, shift_invert_factorization)
from bifurcation.newton import assemble_into, global_scalar
from bifurcation.problem import BifurcationProblem, diff_constant, scaled_form

__all__ = ["StabilitySettings", "Stability", "StabilitySolver", "Mode"]

log = logging.getLogger(__name__)
# A failed eigen-solve is tried once more, with the direct solver with its shift moved by this
# much of the last window
RETRY_SHIFT = 1e-6
_assemble = _compat.assemble
SYMMETRY_TOLERANCE = 1e-8  # relative: see StabilitySolver._symmetric
CANDIDATES = 1e-4  # relative to the window: the pairs whose floor is computed (see the module's doc)
EPSILON = float(np.finfo(float).eps)


@dataclass(frozen=True)
class StabilitySettings:
    """Every setting of the eigen-analysis, with its default.

    nev             eigenvalues wanted nearest the target (grown up to max_nev, see above)
    target          shift of shift-and-invert
    tolerance       SLEPc's relative tolerance on the eigenpairs
    max_iterations  SLEPc's restarts
    zero_tolerance  |Re lambda| up to zero_tolerance * (largest computed |lambda|) is marginal too,
                    besides the floor: a band for modes known to be neutral that a mesh makes only
                    nearly so (default 0: the floor alone decides)
    cluster         eigenvalues within cluster * (median computed |lambda|) of each other at a
                    crossing are one multiple eigenvalue (a mesh breaks an O(2) symmetry only
                    slightly, so the pair splits by far less than the spacing of the spectrum)
    prefix          PETSc options prefix of the EPS (and of its ST/KSP/PC; an iterative inner
                    solver's KSP has prefix + "inner_")
    linear_solver   how shift-and-invert solves (`linear_solvers.LinearSolverSettings`): the
                    default strategy "direct" factorises; "bordering" or "krylov" solve
                    iteratively to the settings' rtol (keep it at least 100 times tighter than
                    `tolerance`: an inexact inverse perturbs the eigenpairs by about its error)
    """

    nev: int = 6
    max_nev: int = 64
    target: float = 0.0
    tolerance: float = 1e-10
    max_iterations: int = 500
    zero_tolerance: float = 0.0
    cluster: float = 1e-2
    prefix: str = "bif_eps_"
    linear_solver: LinearSolverSettings = LinearSolverSettings()

    def __post_init__(self):
        if not (1 <= self.nev <= self.max_nev):
            raise InputError(f"stability setting nev = {self.nev} must lie in [1, max_nev = {self.max_nev}]")
        for name in ("tolerance", "cluster"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise InputError(f"stability setting {name} = {value!r} must be a positive number")
        if not (np.isfinite(self.zero_tolerance) and self.zero_tolerance >= 0):
            raise InputError(f"stability setting zero_tolerance = {self.zero_tolerance!r} must be a number >= 0")


@dataclass
class Mode:
    """An eigenvector: field part (a ghosted field Vec), scalar part, eigenvalue."""

    value: complex
    u: PETSc.Vec
    s: np.ndarray

    def destroy(self) -> None:
        self.u.destroy()


@dataclass
class Stability:
    """The computed eigenvalues (by descending real part) and what follows from them.

    n_unstable counts the eigenvalues with Re lambda above the resolution floor, n_marginal those
    with |Re lambda| at most the floor (see the module's doc): a state with n_unstable == 0 is
    stable only if it is not `marginal`."""

    eigenvalues: np.ndarray
    n_unstable: int
    window: float
    count: str = "window"  # how n_unstable was counted: "inertia" (exact) or "window"
    modes: list[Mode] = field(default_factory=list)
    seconds: float = 0.0
    iterations: int = 0
    floor: float = 0.0
    n_marginal: int = 0

    @property
    def marginal(self) -> bool:
        return self.n_marginal > 0

    def as_record(self) -> dict:
        return {"eigenvalues_re": [float(v.real) for v in self.eigenvalues],
                "eigenvalues_im": [float(v.imag) for v in self.eigenvalues],
                "n_unstable": self.n_unstable, "count": self.count, "window": self.window,
                "floor": self.floor, "n_marginal": self.n_marginal, "marginal": self.marginal}

    def destroy(self) -> None:
        for mode in self.modes:
            mode.destroy()
        self.modes = []


def _error_code(error: BaseException):
    """The PETSc error code of a failed solve: its own, or that of the PETSc error a SystemError
    wraps (slepc4py 3.25 under Python 3.14 reports a failed EPSSolve so); "?" if none."""
    for candidate in (error, error.__cause__, error.__context__):
        if isinstance(candidate, PETSc.Error):
            return candidate.ierr
    return "?"


class StabilitySolver:
    """The EPS, matrices and vectors of one branch's eigen-analysis, made once and reused."""

    def __init__(self, problem: BifurcationProblem, settings: StabilitySettings = StabilitySettings()):
        if problem.mass is None:
            raise InputError("stability needs the problem's mass form (BifurcationProblem.mass)")
        self.problem, self.settings = problem, settings
        self.m = problem.n_scalars
        self.J = _compat.create_matrix(problem.jacobian)
        self.mass_form = problem.bilinear("mass")
        self.M = _compat.create_matrix(self.mass_form)
        self.inner_form = problem.bilinear("inner_product")
        self.inner = None if self.inner_form is None else _compat.create_matrix(self.inner_form)
        self.b = _assemble.create_vector(problem.F)
        self.cols = [self.b.duplicate() for _ in range(self.m)]
        self.rows = [self.b.duplicate() for _ in range(self.m)]
        self.D = np.zeros((self.m, self.m))
        self.A = BorderedMatrix(self.J, self.m)
        self.B = BorderedMatrix(self.M, self.m)
        self.direct = settings.linear_solver.strategy == "direct"
        self._mumps: dict = {}
        self._inner = self._shifted = self._field = None
        self._factorization = None
        if self.direct:
            self._factorization = shift_invert_factorization(problem.comm, problem.u.function_space.mesh.topology.dim,
                                                             self.J.getSize()[0])
            if self._factorization == "mumps":  # given only where read: PETSc reports options set and never read
                self._mumps = SHIFT_INVERT_MUMPS
        else:
            self._shifted = self.J if settings.target == 0 else self.J.duplicate()
            self.inner_counts = {"factor": 0, "solve": 0}
            self.inner_seconds = {"factor": 0.0, "solve": 0.0}
            self._inner = bordered_solver(settings.linear_solver, self._shifted, self.m, settings.prefix + "inner_",
                                          problem.u.function_space.mesh.topology.dim, self.inner_counts,
                                          self.inner_seconds)
            self._field = self.b.duplicate()
        self.eps = self._new_eps()
        self.K = BorderedMatrix(self.J, self.m)
        self._inertia_ksp = None
        self.nev = settings.nev
        self._options_read = False  # whether nev has been read from the options database
        self._hint: list[PETSc.Vec] = []
        self._xr, self._xi = None, None
        self._abs: list[PETSc.Mat] = []  # |A| and |B| for the floor's rounding term
        self.counts = {"solves": 0, "restarts": 0}
        self.seconds = {"assemble": 0.0, "eigen": 0.0}
        self._window = 1.0  # the last solve's window (the largest |lambda - target| kept)

    # -- assembly at the loaded state ------------------------------------------------------
    def _matrix(self, A, form, diagonal: float) -> None:
        A.zeroEntries()
        _assemble.assemble_matrix(A, form, bcs=self.problem.bcs, diagonal=diagonal)
        A.assemble()

    def _assemble(self) -> None:
        p = self.problem
        started = time.perf_counter()
        self._matrix(self.J, p.jacobian, 1.0)
        for k in range(self.m):
            assemble_into(p, self.cols[k], p.F_s[k], True)
            assemble_into(p, self.rows[k], p.G_u[k], False)
        self.D[:] = np.array([[global_scalar(p, form) for form in row] for row in p.G_s]).reshape(self.m, self.m)
        self._matrix(self.M, self.mass_form, 0.0)  # no mass on Dirichlet rows
        A = self.A.update(self.J, self.cols, self.rows, self.D)
        A.scale(-1.0)
        self.B.update(self.M)
        if self.inner is not None:
            self._matrix(self.inner, self.inner_form, 0.0)
        self.seconds["assemble"] += time.perf_counter() - started

    # -- the eigen-solve ---------------------------------------------------------------------
    def _new_eps(self) -> SLEPc.EPS:
        """The EPS of the module's doc (Krylov-Schur, shift-and-invert through the seam)."""
        settings = self.settings
        eps = SLEPc.EPS().create(self.problem.comm)
        eps.setOptionsPrefix(settings.prefix)
        eps.setProblemType(SLEPc.EPS.ProblemType.GNHEP)
        eps.setType(SLEPc.EPS.Type.KRYLOVSCHUR)
        eps.setWhichEigenpairs(SLEPc.EPS.Which.TARGET_MAGNITUDE)
        eps.setTarget(settings.target)
        eps.setTolerances(settings.tolerance, settings.max_iterations)
        st = eps.getST()
        st.setType(SLEPc.ST.Type.SINVERT)
        ksp = st.getKSP()
        ksp.setType("preonly")
        pc = ksp.getPC()
        if self.direct:
            pc.setType("lu")
            pc.setFactorSolverType(self._factorization)
        else:
            st.setMatMode(SLEPc.ST.MatMode.SHELL)  # A - target B is never formed: the seam applies its inverse
            pc.setType(PETSc.PC.Type.PYTHON)
            pc.setPythonContext(_SeamInverse(self))
        self._configured = False
        return eps

    def _renew_eps(self) -> None:
        """A new EPS in place of one whose solve failed. SLEPc 3.22 leaves a failed solve's dense
        projected problem half open (its destruction then fails, "Need to call
        MatDenseRestoreSubMatrix() first"), and every later solve on that EPS fails too."""
        try:
            self.eps.destroy()
        except PETSc.Error:
            pass  # its memory is lost; the solver goes on with the new one
        self.eps = self._new_eps()
        self._set_hint(())  # the failed solve's start vectors go with it

    def _configure(self) -> None:
        self.eps.setOperators(self.A.mat, self.B.mat)
        if not self._configured:
            self.eps.setDimensions(self.nev)
            self.eps.setFromOptions()  # the options database overrides the defaults set above
            if not self._options_read:  # once: a renewed EPS keeps a window widened since
                self.nev = self.eps.getDimensions()[0]
                self._options_read = True
            self._configured = True

    def compute(self, keep_modes: bool = False) -> Stability:
        """Eigenvalues nearest the target at the problem's loaded state (and their modes if asked),
        with their resolution floor and the counts it allows (see the module's doc)."""
        self._assemble()
        started = time.perf_counter()
        if not self.direct:
            self._factor_inner()
        inertia = self._inertia_count() if self.direct and self._symmetric() else None
        self._configure()
        retried = False
        while True:
            self.eps.setDimensions(self.nev, PETSc.DECIDE)
            if self._hint:
                self.eps.setInitialSpace(self._hint)
            try:
                with mumps_defaults(f"{self.settings.prefix}st_", self._mumps):
                    self.eps.solve()
            except (PETSc.Error, SystemError) as error:  # slepc4py 3.25 under Python 3.14: SystemError
                code = _error_code(error)
                # once more on a new EPS from a fresh start; with the direct solver also with the
                # shift moved off the target by RETRY_SHIFT of the last window (at a state within
                # round-off of a branch point A - target B is singular to working precision; the
                # seam's inverse is of A - target B itself, so there the shift stays). A second
                # failure is reported, and the next state gets a new EPS too
                self._renew_eps()
                if retried:
                    raise ConvergenceError(f"eigen-solve failed: shift-and-invert's solve failed twice "
                                           f"(PETSc error {code})") from None
                self._configure()
                shift = RETRY_SHIFT * self._window if self.direct else 0.0
                log.warning("eigen-solve failed (PETSc error %s); once more on a new EPS, shifted by %.2g",
                            code, shift)
                self.eps.setTarget(self.settings.target + shift)
                retried = True
                continue
            if retried:
                self.eps.setTarget(self.settings.target)
            self.counts["solves"] += 1
            converged = self.eps.getConverged()
            if converged < 1:
                reason = self.eps.getConvergedReason()
                raise ConvergenceError(f"eigen-solve found no eigenpair (SLEPc reason {reason}, "
                                       f"{self.eps.getIterationNumber()} restarts)")
            values = np.array([self.eps.getEigenvalue(i) for i in range(converged)], dtype=complex)
            # SLEPc may converge more pairs than asked for, depending on the run: keep the nev nearest
            # the target, so that results do not depend on the number of ranks
            nearest = np.argsort(np.abs(values - self.settings.target), kind="stable")[: self.nev]
            values = values[nearest]
            if not np.all(np.isfinite(values)):
                raise ConvergenceError("eigen-solve returned a non-finite eigenvalue")
            scale = float(np.max(np.abs(values - self.settings.target)))
            self._window = scale
            unstable = values.real > self.settings.zero_tolerance * scale  # the floor only once the window is set
            if inertia is None and unstable.all() and self.nev < self.settings.max_nev:
                self.nev = min(2 * self.nev, self.settings.max_nev)
                log.info("all %d computed eigenvalues unstable: widening the window to nev = %d", converged, self.nev)
                continue
            break
        floor = self._floor(nearest, values, scale)
        threshold = max(floor, self.settings.zero_tolerance * scale)
        unstable = values.real > threshold
        marginal = np.abs(values.real) <= threshold
        order = np.argsort(-values.real, kind="stable")
        pairs = nearest[order]  # SLEPc's indices of the kept pairs
        self._set_hint(pairs)
        modes = [self._mode(i, v) for i, v in zip(pairs, values[order])] if keep_modes else []
        self.counts["restarts"] += self.eps.getIterationNumber()
        if inertia is not None and marginal.any():
            # the eigenvalues above the floor (see the module's doc); a shift by a mass that is not
            # symmetric would break the symmetric factorisation: the window's count then
            symmetric_mass = self.M.isSymmetric(SYMMETRY_TOLERANCE * self.M.norm(PETSc.NormType.INFINITY))
            inertia = self._inertia_count(threshold) if symmetric_mass else None
        seconds = time.perf_counter() - started
        self.seconds["eigen"] += seconds
        n_unstable, count = (int(unstable.sum()), "window") if inertia is None else (inertia, "inertia")
        return Stability(values[order], n_unstable, scale, count, modes, seconds, self.eps.getIterationNumber(),
                         floor, int(marginal.sum()))

    # -- the resolution floor ----------------------------------------------------------------
    def _absolute(self) -> list[PETSc.Mat]:
        """[|A|, |B|] (entrywise), of the matrices as last assembled."""
        sources = (self.A.mat, self.B.mat)
        if not self._abs:
            self._abs = [source.duplicate(copy=True) for source in sources]
        for source, target in zip(sources, self._abs):
            ai, aj, av = source.getValuesCSR()
            target.setValuesCSR(ai, aj, np.abs(av))
            target.assemble()
        return self._abs

    def _floor(self, nearest: np.ndarray, values: np.ndarray, scale: float) -> float:
        """The largest a-posteriori error bound floor_i among the candidate pairs (module's doc)."""
        comm = self.problem.comm
        distance = np.abs(values - self.settings.target)
        closest = int(np.argmin(distance))
        chosen = [k for k in range(len(values)) if k == closest or distance[k] <= CANDIDATES * scale]
        A, B = self.A.mat, self.B.mat
        absA, absB = self._absolute()
        transposed = self.eps.getST().getKSP().solveTranspose
        xr, xi = self._vectors()
        work, other = xr.duplicate(), xr.duplicate()

        def apply(operation, vec):
            """A real linear operation(in, out) on Vecs applied to a complex local array."""
            parts = []
            for part in (vec.real, vec.imag):
                work.getArray()[:] = part
                operation(work, other)
                parts.append(other.getArray(readonly=True).copy())
            return parts[0] + 1j * parts[1]

        def dot(a, b, conjugate=True):  # conj(a) . b (or a . b) over every rank
            return complex(comm.allreduce(complex(np.vdot(a, b) if conjugate else np.dot(a, b))))

        X, BX, terms = [], [], []
        for k in chosen:
            self.eps.getEigenvector(int(nearest[k]), xr, xi)
            x = xr.getArray(readonly=True) + 1j * xi.getArray(readonly=True)
            x = x / math.sqrt(dot(x, x).real)
            Bx = apply(B.mult, x)
            residual = apply(A.mult, x) - values[k] * Bx
            rounding = apply(absA.mult, np.abs(x)).real + abs(values[k]) * apply(absB.mult, np.abs(x)).real
            terms.append(math.sqrt(dot(residual, residual).real) + EPSILON * math.sqrt(dot(rounding, rounding).real))
            X.append(x)
            BX.append(Bx)
        # one step of inverse iteration with the transpose, (A - target B)^{-T} B^T x, then the
        # combinations y_i = sum_j C_ji z_j dual to the right vectors, y_i^T B x_l = delta_il (left
        # vectors of A^T y = lambda B^T y: unconjugated, as complex pairs of a real problem have)
        Z = [apply(transposed, apply(B.multTranspose, x)) for x in X]
        for vec in (work, other):
            vec.destroy()
        W = np.array([[dot(z, bx, conjugate=False) for bx in BX] for z in Z])  # W[j, l] = z_j^T B x_l
        try:
            C = np.linalg.inv(W).T
        except np.linalg.LinAlgError:
            raise ConvergenceError("the eigen-solve's left vectors are singular: no resolution floor") from None
        floors = []
        for i, term in enumerate(terms):
            y = sum(C[j, i] * Z[j] for j in range(len(Z)))
            floors.append(math.sqrt(dot(y, y).real) * term)  # kappa_i = ||y_i||, as y_i^T B x_i = 1
        floor = float(max(floors))
        if not math.isfinite(floor):
            raise ConvergenceError("the eigen-solve's resolution floor is not finite")
        return floor

    def _symmetric(self) -> bool:
        """J symmetric and each border column parallel to its constraint row, to SYMMETRY_TOLERANCE.

        Not to round-off: next to a branch point the corrector leaves noise of round-off/|lambda|
        along the critical mode (1e-10 seen), which breaks the symmetry of a homogeneous state's
        J at that level; the symmetric factorisation then counts the eigenvalues of J's symmetric
        part, which differ from J's by that much, so only eigenvalues within it of zero are at stake."""
        tolerance = SYMMETRY_TOLERANCE * self.J.norm(PETSc.NormType.INFINITY)
        if not self.J.isSymmetric(tolerance):
            return False
        for col, row in zip(self.cols, self.rows):
            size = row.dot(row)
            if size == 0 or col.norm() == 0:
                return False
            rest = col.copy()  # the part of the column orthogonal to the row: sin of their angle
            rest.axpy(-col.dot(row) / size, row)
            parallel = rest.norm() <= SYMMETRY_TOLERANCE * col.norm()
            rest.destroy()
            if not parallel:
                return False
        return True

    def _inertia_count(self, shift: float = 0.0) -> int:
        """Negative pivots of [[J + shift M, G_u^T], [G_u, 0]] minus the constraints: the number of
        eigenvalues above `shift` (see the module's doc)."""
        J = self.J
        if shift:
            J = self.J.duplicate(copy=True)
            J.axpy(shift, self.M, structure=PETSc.Mat.Structure.SUBSET_NONZERO_PATTERN)
        K = self.K.update(J, self.rows, self.rows)
        if shift:
            J.destroy()  # the nest keeps its reference until the next update replaces it
        inertia = f"{self.settings.prefix}inertia_"
        if self._inertia_ksp is None:
            ksp = self._inertia_ksp = PETSc.KSP().create(self.problem.comm)
            ksp.setOptionsPrefix(inertia)
            ksp.setType("preonly")
            pc = ksp.getPC()
            pc.setType("cholesky")
            pc.setFactorSolverType("mumps")
            ksp.setFromOptions()
        self._inertia_ksp.setOperators(K)
        with mumps_defaults(inertia, INERTIA_MUMPS):
            self._inertia_ksp.setUp()
        negative = self._inertia_ksp.getPC().getFactorMatrix().getInertia()[0]
        return int(negative) - self.m

    # -- an iterative inner solve (strategies other than direct) --------------------------------
    def _factor_inner(self) -> None:
        """The seam's solver set up for A - target B = -[[J + target M, B], [C^T, D]] at this state."""
        if self._shifted is not self.J:
            self.J.copy(self._shifted, structure=PETSc.Mat.Structure.SAME_NONZERO_PATTERN)
            self._shifted.axpy(self.settings.target, self.M, structure=PETSc.Mat.Structure.SUBSET_NONZERO_PATTERN)
        try:
            self._inner.factor(self.cols, self.rows, self.D)
        except np.linalg.LinAlgError as error:
            raise ConvergenceError(f"eigen-solve: shift-and-invert's solver could not be set up ({error})") from None

    def apply_inverse(self, b: PETSc.Vec, x: PETSc.Vec, transpose: bool) -> None:
        """x = (A - target B)^{-1} b (its transpose if asked), by the seam's bordered solver."""
        g = self.A.split(b, self._field)
        u, y = self._inner.solve(self._field, g, transpose)
        self.A.join(u, y, x).scale(-1.0)
        u.destroy()

    def _vectors(self):
        if self._xr is None:
            self._xr, self._xi = self.A.mat.createVecs()[0], self.A.mat.createVecs()[0]
        return self._xr, self._xi

    def _set_hint(self, order) -> None:
        for vec in self._hint:
            vec.destroy()
        self._hint = []
        xr, xi = self._vectors()
        for i in order:
            self.eps.getEigenvector(int(i), xr, xi)
            self._hint.append(xr.copy())

    def _mode(self, index: int, value: complex) -> Mode:
        xr, xi = self._vectors()
        self.eps.getEigenvector(int(index), xr, xi)
        u = self.b.duplicate()
        s = self.A.split(xr, u)
        size = self.norm(u)
        if size > 0:
            u.scale(1.0 / size)
            s = s / size
        return Mode(complex(value), u, s)

    def inner_dot(self, a: PETSc.Vec, b: PETSc.Vec) -> float:
        """Fields a and b in the problem's inner product (Euclidean/N without one), as last assembled."""
        if self.inner is None:
            return float(a.dot(b) / a.getSize())
        work = a.duplicate()
        self.inner.mult(a, work)
        value = float(work.dot(b))
        work.destroy()
        return value

    def norm(self, u: PETSc.Vec) -> float:
        return float(np.sqrt(max(self.inner_dot(u, u), 0.0)))

    def left_null_vector(self, right: Mode, steps: int = 2) -> tuple[PETSc.Vec, np.ndarray]:
        """(field, scalars) of the left null vector of the bordered Jacobian at a singular point:
        inverse iteration with its transpose, on the factorisation of the last compute()."""
        ksp = self.eps.getST().getKSP()
        w, work = self._vectors()
        self.A.join(right.u, right.s, w)
        for _ in range(steps):
            ksp.solveTranspose(w, work)
            work.normalize()
            work.copy(w)
        field = self.b.duplicate()
        return field, self.A.split(w, field)

    def destroy(self) -> None:
        self.eps.destroy()
        for matrix in self._abs:
            matrix.destroy()
        if self._inertia_ksp is not None:
            self._inertia_ksp.destroy()
        self.K.destroy()
        if self._inner is not None:
            self._inner.destroy()
        if self._shifted is not None and self._shifted is not self.J:
            self._shifted.destroy()
        for obj in (self._field, self.J, self.M, self.inner, self.b, *self.cols, *self.rows, self._xr, self._xi, *self._hint):
            if obj is not None:
                obj.destroy()
        self.A.destroy()
        self.B.destroy()


class _SeamInverse:
    """SLEPc's shift-and-invert preconditioner (a preonly KSP applies only it) by the seam's solver."""

    def __init__(self, solver: StabilitySolver):
        self.solver = solver

    def apply(self, pc, b, x):
        self.solver.apply_inverse(b, x, False)

    def applyTranspose(self, pc, b, x):
        self.solver.apply_inverse(b, x, True)


def second_variation_forms(problem: BifurcationProblem):
    """Compiled forms of d^2/dt^2 (F, G)(u + t phi, s + t phi_s) at t = 0, with the direction held in
    (phi Function, phi_s Constants) that the caller sets: (phi, phi_s, F_form, [G_forms]); built
    once per problem."""
    from dolfinx import fem

    if "second_variation" in problem._cache:
        return problem._cache["second_variation"]

    V = problem.u.function_space
    phi = fem.Function(V)
    phi_s = [fem.Constant(V.mesh, PETSc.ScalarType(0.0)) for _ in range(problem.n_scalars)]

    def directional(form):
        result = ufl.derivative(form, problem.u, phi)
        for c, direction in zip(problem.scalars.values(), phi_s):
            result = result + scaled_form(diff_constant(form, c), direction)
        return result

    def second(form):
        return directional(directional(form))

    F2 = problem._form(("D2F",), lambda: second(problem.residual))
    G2 = [problem._form(("D2G", j), lambda g=g: second(g)) for j, g in enumerate(problem.constraints)]
    problem._cache["second_variation"] = phi, phi_s, F2, G2
    return phi, phi_s, F2, G2
