"""Two-parameter continuation of folds by the minimally augmented system, and cusp detection.

Along a fold curve in the (lambda, mu) plane the unknowns are (u, s, lambda) at each mu, and
the equations F = 0, G = 0 are completed by one scalar, sigma = 0 (Govaerts, "Numerical methods
for bifurcations of dynamical equilibria", SIAM 2000, Ch. 4): with A = d(F, G)/d(u, s),

    [ A    b ] [v    ]   [0]          [ A^T  c ] [w     ]   [0]
    [ c^T  0 ] [sigma] = [1],         [ b^T  0 ] [sigma'] = [1],

sigma vanishes exactly where A is singular, and its derivatives are sigma_z = -w^T (A_z v),
here the derivatives of the rank-0 form Q = <w, A(u, s; lambda, mu) v> with v and w frozen:
second derivatives of the residual come from UFL, never finite differences. On a fold curve A,
and often J, is singular while both bordered systems are not: both are solved by bordered
solvers of the run's strategy (`linear_solvers`, direct by default) on one assembly of J per
iterate (`newton.Assembler`), the null-vector system once per iterate for v and, transposed,
for w, the Newton system once per iterate and row.
b and c are updated to the last w and v at every accepted point.

A cusp, where the fold curve ends (two fold curves meet and the fold disappears), is where the
quadratic coefficient w^T A_uu[v, v] of the fold vanishes: the test function `Cusp()` is
-dsigma/d(u, s) . v, located on the curve like any event.

The `FoldSystem` is a `newton.BorderedSystem` with State = (u, (s, lambda), mu),
so the continuation loop, step control, events and streaming of `continuation` are reused.

Branch-point curves. A symmetry-breaking pitchfork of a symmetric branch is not a regular
point of the fold system: there w^T A_uu[v, v] = 0 by the symmetry, so (v, 0) is in the kernel
of its Newton matrix. `BranchPointSystem` (Moore's system, see its doc) adds one unknown xi and
one phase equation and is regular there; `branch_point_curve` continues a located pitchfork in a
second parameter. On such a curve the pitchfork degenerates where its cubic coefficient
vanishes (`DegeneratePitchfork`): it turns from sub- to supercritical, and the fold curve of the
bifurcating branch ends there.
"""
from __future__ import annotations

import logging
import math

import numpy as np
import ufl
from dolfinx import fem
from petsc4py import PETSc

from bifurcation import _compat
from bifurcation.continuation import Branch, ContinuationSettings, JsonLines, drive
from bifurcation.errors import InputError
from bifurcation.events import Event, TestFunction
from bifurcation.linear_solvers import LinearSolverSettings, bordered_solver
from bifurcation.newton import AssembledSystem, Assembler, State, load_field, same_state
from bifurcation.problem import BifurcationProblem, _compiled, diff_constant, scaled_form

__all__ = ["FoldSystem", "BranchPointSystem", "Cusp", "DegeneratePitchfork", "fold_curve", "branch_point_curve"]

log = logging.getLogger(__name__)


class FoldSystem(AssembledSystem):
    """F = 0, G = 0, sigma = 0 in (u, s, lambda) with mu continued; a `newton.BorderedSystem`."""

    extra_unknowns = 0  # scalar unknowns after lambda (a subclass's), each with one more equation

    def __init__(self, problem: BifurcationProblem, free: str, parameter: str, prefix: str = "bif_fold_",
                 field_weight: float = 1.0, solver_settings: LinearSolverSettings = LinearSolverSettings()):
        if free == parameter:
            raise InputError("a fold curve needs two different parameters")
        self.problem, self.free, self.parameter = problem, free, parameter
        self.base = self.assembly = Assembler(problem, free, field_weight)
        self.m0 = problem.n_scalars
        self.m = self.m0 + 1 + self.extra_unknowns  # scalars seen by the engine: problem's s, lambda, extras
        self.b = self.base.b
        self.weight = self.base.weight
        self.counts, self.seconds = self.base.counts, self.base.seconds
        self.F_mu, self.G_mu = problem.parameter_forms(parameter)
        self.col_mu = self.b.duplicate()
        # Null vectors and their bordering vectors (field part as Functions, scalar part as arrays).
        V = problem.u.function_space
        self.v_fn, self.w_fn = fem.Function(V), fem.Function(V)
        self.v_s = [fem.Constant(V.mesh, PETSc.ScalarType(0.0)) for _ in range(self.m0)]
        self.w_s = [fem.Constant(V.mesh, PETSc.ScalarType(0.0)) for _ in range(self.m0)]
        self.border_b = None  # (Vec, array): right border of A (approximate left null vector)
        self.border_c = None  # (Vec, array): bottom border of A (approximate right null vector)
        self._compile_sigma()
        self.sigma = 0.0
        self.G = np.zeros(self.m)
        self._vec = _compat.petsc_vector
        # [A b; c^T 0] (k = m0 + 1) and the Newton system in (u, s, lambda, mu) (k = m0 + 2), both on base.A
        self.null_solver, self.newton_solver = (
            bordered_solver(solver_settings, self.base.A, k, prefix, self.base.tdim, self.counts, self.seconds)
            for k in (self.m0 + 1, self.m0 + 2 + self.extra_unknowns))
        self._row_u = self.b.duplicate()
        self._row: State | None = None

    # -- the forms of Q = <w, A v> and its derivatives --------------------------------------
    def _directional(self, form):
        """d(form)[v]: the derivative along the null vector (v_fn, v_s)."""
        p = self.problem
        result = ufl.derivative(form, p.u, self.v_fn)
        for c, vs in zip(p.scalars.values(), self.v_s):
            result = result + scaled_form(diff_constant(form, c), vs)
        return result

    def _null_forms(self):
        """(A v, the rank-1 form of the field rows; Q = <w, A v>, rank 0)."""
        p = self.problem
        Av = self._directional(p.residual)
        Q = ufl.replace(Av, {p.residual.arguments()[0]: self.w_fn})
        for g, ws in zip(p.constraints, self.w_s):
            Q = Q + scaled_form(self._directional(g), ws)
        return Av, Q

    def _compile_sigma(self):
        p = self.problem
        test = ufl.TestFunction(p.u.function_space)
        scalars = list(p.scalars.values())
        _, Q = self._null_forms()
        compile_ = lambda form: _compiled(form, p.compile_options)
        self.Q_u = compile_(ufl.derivative(Q, p.u, test))
        self.Q_s = [compile_(diff_constant(Q, c)) for c in scalars]
        self.Q_free = compile_(diff_constant(Q, p.constant(self.free)))
        self.Q_mu = compile_(diff_constant(Q, p.constant(self.parameter)))
        self.sigma_u = self.b.duplicate()

    # -- state ------------------------------------------------------------------------------
    def state(self) -> State:
        p = self.problem
        return State(p.x.copy(), np.append(p.get_scalars(), p.get_parameter(self.free)), p.get_parameter(self.parameter))

    def load(self, state: State) -> None:
        load_field(self.problem, state.u, state.s[: self.m0])
        self.problem.set_parameter(self.free, state.s[self.m0])
        self.problem.set_parameter(self.parameter, state.p)

    def scaled_residual(self) -> float:
        """The assembler's scaled residual of (F, G), and sigma against the size of its
        linearised terms (|sigma_u|_1 |v|-like: the row of the Newton system it heads)."""
        size = self.sigma_u.norm(PETSc.NormType.N1) + float(np.abs(self.sigma_s).sum()) + abs(self.sigma_free) \
            + abs(self.sigma_mu)
        return max(self.base.scaled_residual(), abs(self.sigma) / size if size > 0 else abs(self.sigma))


    def set_borders(self, v: tuple, w: tuple) -> None:
        """Bordering vectors b (~ left null vector w) and c (~ right null vector v), each (Vec, array)."""
        def unit(pair):
            vec, arr = pair[0].copy(), np.array(pair[1], dtype=float)
            size = np.sqrt(vec.dot(vec) + arr @ arr)
            vec.scale(1.0 / size)
            return vec, arr / size
        self.border_c, self.border_b = unit(v), unit(w)

    # -- assembly -----------------------------------------------------------------------------
    def residual(self) -> None:
        """F, G at the loaded state, J there, and sigma from the bordered null-vector system."""
        base = self.base
        base.residual()
        base.jacobian()
        m0 = self.m0
        (bu, bs), (cu, cs) = self.border_b, self.border_c
        # [A b; c^T 0][v; sigma] = [0; 1] with A = [[J, F_s], [G_u^T, G_s]]; w from the transpose
        D = np.zeros((m0 + 1, m0 + 1))
        D[:m0, :m0] = base.D[:, :m0]
        D[:m0, m0] = bs
        D[m0, :m0] = cs
        self.null_solver.factor([*base.cols[:m0], bu], [*base.G_u, cu], D)
        zero = self.b.duplicate()
        zero.set(0.0)
        unit = np.append(np.zeros(m0), 1.0)
        try:
            v, y = self.null_solver.solve(zero, unit)
            w, yw = self.null_solver.solve(zero, unit, transpose=True)
        except np.linalg.LinAlgError as error:
            # sigma undefined: a non-finite residual, which the corrector reports and the
            # continuation answers with a shorter step; v and w stay those of the last state
            log.info("null vectors at %s = %.10g: %s", self.parameter, self.problem.get_parameter(self.parameter), error)
            self.sigma = math.nan
        else:
            self.v, self.w = (v, y[:m0]), (w, yw[:m0])
            self.sigma = y[m0]
        finally:
            zero.destroy()
        self.G = np.append(base.G, self.sigma)

    def jacobian(self) -> None:
        """Derivatives of sigma, F_mu and G_mu at the state of the last `residual()`."""
        p = self.problem
        v, v_s = self.v
        w, w_s = self.w
        v.copy(self._vec(self.v_fn))
        w.copy(self._vec(self.w_fn))
        for fn in (self.v_fn, self.w_fn):
            self._vec(fn).ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        for c, value in zip(self.v_s, v_s):
            c.value = value
        for c, value in zip(self.w_s, w_s):
            c.value = value
        self.vector(self.sigma_u, self.Q_u, True)
        self.sigma_u.scale(-1.0)
        self.sigma_s = np.array([-self.scalar(form) for form in self.Q_s])
        self.sigma_free = -self.scalar(self.Q_free)
        self.sigma_mu = -self.scalar(self.Q_mu)
        self.vector(self.col_mu, self.F_mu, True)
        self.D_mu = np.array([self.scalar(form) for form in self.G_mu])
        self._row = None

    def accepted(self) -> None:
        """At an accepted point: the new null vectors become the bordering vectors."""
        self.set_borders(self.v, self.w)

    def cusp_test(self) -> float:
        """-dsigma/d(u, s) along the null vector v: w^T A_uu[v, v], zero at a cusp."""
        v, v_s = self.v
        return self.sigma_u.dot(v) + float(self.sigma_s @ v_s)

    def _extra_borders(self) -> tuple[list, list]:
        """The border columns and rows of a subclass's extra unknowns and equations (none here)."""
        return [], []

    def _newton_borders(self, row: State) -> tuple[list, list, np.ndarray]:
        """The border columns, rows and D of the Newton system in (u, s, lambda, extras, mu) with the
        arclength row (the extra equations' D entries are zero: they do not depend on the scalars)."""
        base, m0 = self.base, self.m0
        k = m0 + 2 + self.extra_unknowns
        D = np.zeros((k, k))
        D[:m0, : m0 + 1] = base.D
        D[:m0, -1] = self.D_mu
        D[m0, :m0] = self.sigma_s
        D[m0, m0] = self.sigma_free
        D[m0, -1] = self.sigma_mu
        D[-1, :-1] = row.s
        D[-1, -1] = row.p
        cols, rows = self._extra_borders()
        return [*base.cols, *cols, self.col_mu], [*base.G_u, self.sigma_u, *rows, self._row_u], D

    def solve(self, row: State, f, g, h: float = 0.0, with_parameter: bool = True) -> State:
        """The Newton/tangent system of (F, G, sigma, arclength) in (u, s, lambda, mu) (always with mu)."""
        if self._row is None or not same_state(self._row, row, self.problem.comm):
            row.u.copy(self._row_u)
            self._row_u.scale(self.weight)
            self.newton_solver.factor(*self._newton_borders(row))
            if self._row is not None:
                self._row.destroy()
            self._row = row.copy()
        x, y = self.newton_solver.solve(f, np.append(g, h))
        return State(x, y[: self.m], y[self.m])

    def destroy(self) -> None:
        for solver in (self.null_solver, self.newton_solver):
            solver.destroy()
        self._row_u.destroy()
        self.base.destroy()


class BranchPointSystem(FoldSystem):
    """Moore's system for a symmetry-breaking branch point, continued in mu; a `newton.BorderedSystem`.

    At a pitchfork of a Z2-symmetric problem the fold system is singular: its kernel is the
    antisymmetric null vector v itself (sigma_u . v = -w^T A_uu[v, v] vanishes by the symmetry).
    The regular system adds an unknown xi and one equation,

        F(u, s; lambda, mu) + xi psi = 0,   G = 0,   sigma = 0,   <phi, u - u_0> = 0,

    in (u, s, lambda, xi), State.s = (s, lambda, xi). psi (~ the left null vector w) is not in the
    range of A, so xi takes up the one direction F misses; phi (~ v) pins the antisymmetric part of
    u, the kernel's direction. At a solution w^T F = 0 for a symmetric u, so xi = 0 there: the
    solutions are the branch points of the symmetric branch. psi, phi and u_0 are fixed for the
    whole curve (`set_symmetry`); the borders b, c of sigma follow the null vectors as in the fold system.
    """

    extra_unknowns = 1

    def __init__(self, problem: BifurcationProblem, free: str, parameter: str, prefix: str = "bif_fold_",
                 field_weight: float = 1.0, solver_settings: LinearSolverSettings = LinearSolverSettings()):
        super().__init__(problem, free, parameter, prefix, field_weight, solver_settings)
        self.xi = 0.0
        self.psi, self.phi = self.b.duplicate(), self.b.duplicate()
        self.phase0 = 0.0

    def set_symmetry(self, psi: PETSc.Vec, phi: PETSc.Vec, u0: PETSc.Vec) -> None:
        """The fixed direction psi of xi and the phase row phi (normalised copies), the phase's origin u0."""
        for source, target in ((psi, self.psi), (phi, self.phi)):
            source.copy(target)
            target.scale(1.0 / target.norm())
        self.phase0 = self.phi.dot(u0)

    def state(self) -> State:
        x = super().state()
        x.s = np.append(x.s, self.xi)
        return x

    def load(self, state: State) -> None:
        super().load(State(state.u, state.s[: self.m0 + 1], state.p))
        self.xi = float(state.s[self.m0 + 1])

    def residual(self) -> None:
        """F + xi psi, G, sigma and the phase at the loaded state."""
        super().residual()
        self.b.axpy(self.xi, self.psi)
        self.phase = self.phi.dot(self.problem.x) - self.phase0
        self.G = np.append(self.G, self.phase)

    def scaled_residual(self) -> float:
        """The fold system's, and the phase against |phi|_1 (1 + |u|_inf)."""
        size = self.phi.norm(PETSc.NormType.N1) * (1.0 + self.problem.x.norm(PETSc.NormType.INFINITY))
        return max(super().scaled_residual(), abs(self.phase) / size)

    def _extra_borders(self) -> tuple[list, list]:
        """The column psi (of xi) and the phase row phi."""
        return [self.psi], [self.phi]

    def _compile_cubic(self):
        p = self.problem
        d = self._directional
        compile_ = lambda form: _compiled(form, p.compile_options)
        Av, Q = self._null_forms()
        self._cubic_forms = (compile_(d(Av)), [compile_(d(d(g))) for g in p.constraints], compile_(d(d(Q))))
        self._A_vv = self.b.duplicate()

    def cubic_test(self) -> float:
        """The pitchfork's cubic coefficient w^T (A_uuu[v, v, v] + 3 A_uu[v, phi]), A phi = -A_uu[v, v]
        (phi normal to c): zero where the pitchfork turns from sub- to supercritical, the end of the
        fold curve of the bifurcating branch. Needs `jacobian()` at the state (v, w, sigma_u there)."""
        if not hasattr(self, "_cubic_forms"):
            self._compile_cubic()
        R_vv, G_vv, Q_vv = self._cubic_forms
        self.vector(self._A_vv, R_vv, True)
        self._A_vv.scale(-1.0)
        rhs = np.append([-self.scalar(form) for form in G_vv], 0.0)
        phi, y = self.null_solver.solve(self._A_vv, rhs)
        quadratic = -(self.sigma_u.dot(phi) + float(self.sigma_s @ y[: self.m0]))  # w^T A_uu[v, phi]
        phi.destroy()
        return self.scalar(Q_vv) + 3.0 * quadratic

    def destroy(self) -> None:
        self.psi.destroy()
        self.phi.destroy()
        if hasattr(self, "_A_vv"):
            self._A_vv.destroy()
        super().destroy()


def Cusp(kind: str = "cusp", noise: float = 1e-8) -> TestFunction:
    return TestFunction(kind, lambda system, state, t: system.cusp_test(), "w.A_uu[v,v]", noise)


def _start_in(problem: BifurcationProblem, parameter: str, bounds, what: str) -> tuple[float, float, float]:
    """(lo, hi, the start value of `parameter`); InputError unless lo <= start <= hi."""
    lo, hi = float(min(bounds)), float(max(bounds))
    mu0 = problem.get_parameter(parameter)
    if not lo <= mu0 <= hi:
        raise InputError(f"start value {parameter} = {mu0:g} outside the {what} range [{lo:g}, {hi:g}]")
    return lo, hi, mu0


def fold_curve(problem: BifurcationProblem, fold: Event, parameter: str, bounds: tuple[float, float],
               settings: ContinuationSettings = ContinuationSettings(prefix="bif_fold_"), events=None,
               stream=None) -> Branch:
    """Continue the fold `fold` (located with keep_event_states=True) in `parameter` within bounds.

    The fold's own continuation parameter (fold.parameter) becomes an unknown; the returned
    Branch has one point per fold on the curve (parameters hold both values) and the cusps
    found on the way (events of kind `cusp`).
    """
    if fold.state is None or fold.tangent is None:
        raise InputError("the fold must be located with keep_event_states=True")
    lo, hi, mu0 = _start_in(problem, parameter, bounds, "fold-curve")
    system = FoldSystem(problem, fold.parameter, parameter, settings.prefix, settings.field_weight,
                        settings.linear_solver)
    x = State(fold.state.u.copy(), np.append(fold.state.s, fold.state.p), mu0)
    t = fold.tangent  # at a fold the tangent is the null vector of A (its parameter part vanishes)
    system.set_borders((t.u, t.s), (t.u, t.s))
    system.load(x)
    return drive(system, Branch(parameter), (lo, hi), settings, list(events if events is not None else [Cusp()]),
                 JsonLines(stream), False)


def DegeneratePitchfork(kind: str = "degenerate_pitchfork", noise: float = 1e-8) -> TestFunction:
    """On a branch-point curve: the pitchfork's cubic coefficient (`BranchPointSystem.cubic_test`)."""
    return TestFunction(kind, lambda system, state, t: system.cubic_test(), "w.(A_uuu[v,v,v] + 3 A_uu[v,phi])", noise)


def branch_point_curve(problem: BifurcationProblem, point, parameter: str, bounds: tuple[float, float],
                       settings: ContinuationSettings = ContinuationSettings(prefix="bif_fold_"), events=None,
                       stream=None) -> Branch:
    """Continue the symmetry-breaking branch point `point` (a `branch_points.BranchPoint` of a
    symmetric branch, located with keep_event_states=True, its kernel simple) in `parameter`
    within bounds, by `BranchPointSystem`.

    The branch point's own parameter (point.parameter) becomes an unknown; the returned Branch
    has one point per branch point on the curve (parameters hold both values; the scalar `xi`
    is not reported: it is zero to round-off) and the events of `events` (default none).
    """
    if point.state is None or not point.modes:
        raise InputError("the branch point must be located with keep_event_states=True")
    if point.multiplicity != 1:
        raise InputError(f"a branch-point curve needs a simple kernel; this one has multiplicity {point.multiplicity}")
    lo, hi, mu0 = _start_in(problem, parameter, bounds, "branch-point-curve")
    system = BranchPointSystem(problem, point.parameter, parameter, settings.prefix, settings.field_weight,
                               settings.linear_solver)
    mode = point.modes[0]
    x = State(point.state.u.copy(), np.append(point.state.s, [point.state.p, 0.0]), mu0)
    system.set_borders((mode.u, mode.s), (mode.u, mode.s))
    system.set_symmetry(mode.u, mode.u, x.u)
    system.load(x)
    system.residual()  # the null vectors there: w fixes psi, v the phase row
    system.set_symmetry(system.w[0], system.v[0], x.u)
    system.accepted()
    return drive(system, Branch(parameter), (lo, hi), settings, list(events or []), JsonLines(stream), False)
