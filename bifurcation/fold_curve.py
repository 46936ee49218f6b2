"""Two-parameter continuation of folds by the minimally augmented system, and cusp detection.

Along a fold curve in the (lambda, mu) plane the unknowns are (u, s, lambda) at each mu, and
the equations F = 0, G = 0 are completed by one scalar, sigma = 0 (Govaerts, "Numerical methods
for bifurcations of dynamical equilibria", SIAM 2000, Ch. 4): with A = d(F, G)/d(u, s),

    [ A    b ] [v    ]   [0]          [ A^T  c ] [w     ]   [0]
    [ c^T  0 ] [sigma] = [1],         [ b^T  0 ] [sigma'] = [1],

sigma vanishes exactly where A is singular, and its derivatives are sigma_z = -w^T (A_z v),
here the derivatives of the rank-0 form Q = <w, A(u, s; lambda, mu) v> with v and w frozen:
second derivatives of the residual come from UFL, never finite differences. Every linear
solve is block elimination on the one factorisation of J (and its transpose) per iterate.
b and c are updated to the last w and v at every accepted point.

A cusp, where the fold curve ends (two fold curves meet and the fold disappears), is where the
quadratic coefficient w^T A_uu[v, v] of the fold vanishes: the test function `Cusp()` is
-dsigma/d(u, s) . v, located on the curve like any event.

The `FoldSystem` speaks the interface of `newton.LinearSystem` with State = (u, (s, lambda), mu),
so the continuation loop, step control, events and streaming of `continuation` are reused.
"""
from __future__ import annotations

import numpy as np
import ufl
from dolfinx import fem
from petsc4py import PETSc
from ufl.algorithms.map_integrands import map_integrands

from bifurcation import _compat
from bifurcation.continuation import Branch, ContinuationSettings, JsonLines, run
from bifurcation.errors import InputError
from bifurcation.events import Event, TestFunction
from bifurcation.newton import LinearSystem, State, block_solve
from bifurcation.problem import BifurcationProblem, _compiled, diff_constant

__all__ = ["FoldSystem", "Cusp", "fold_curve"]


def _scaled(form: ufl.Form, factor) -> ufl.Form:
    return map_integrands(lambda integrand: factor * integrand, form)


class FoldSystem:
    """F = 0, G = 0, sigma = 0 in (u, s, lambda) with mu continued; the LinearSystem interface."""

    def __init__(self, problem: BifurcationProblem, free: str, parameter: str, prefix: str = "bif_fold_",
                 field_weight: float = 1.0):
        if free == parameter:
            raise InputError("a fold curve needs two different parameters")
        self.problem, self.free, self.parameter = problem, free, parameter
        self.base = LinearSystem(problem, free, prefix, field_weight, refine=0)
        self.m0 = problem.n_scalars
        self.m = self.m0 + 1  # scalars seen by the engine: problem's s, then lambda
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

    # -- the forms of Q = <w, A v> and its derivatives --------------------------------------
    def _compile_sigma(self):
        p = self.problem
        test = ufl.TestFunction(p.u.function_space)
        scalars = list(p.scalars.values())
        Av = ufl.derivative(p.residual, p.u, self.v_fn)
        for c, vs in zip(scalars, self.v_s):
            Av = Av + _scaled(diff_constant(p.residual, c), vs)
        Q = ufl.replace(Av, {p.residual.arguments()[0]: self.w_fn})
        for g, ws in zip(p.constraints, self.w_s):
            Gv = ufl.derivative(g, p.u, self.v_fn)
            for c, vs in zip(scalars, self.v_s):
                Gv = Gv + _scaled(diff_constant(g, c), vs)
            Q = Q + _scaled(Gv, ws)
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
        state.u.copy(self.problem.x)
        self.problem.x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        self.problem.set_scalars(state.s[: self.m0])
        self.problem.set_parameter(self.free, state.s[self.m0])
        self.problem.set_parameter(self.parameter, state.p)

    def zero_state(self) -> State:
        u = self.b.duplicate()
        u.set(0.0)
        return State(u, np.zeros(self.m), 0.0)

    def dot(self, a: State, b: State) -> float:
        return self.base.dot(a, b)

    def norm(self, a: State) -> float:
        return self.base.norm(a)

    def _scalar(self, form) -> float:
        return self.base._scalar(form)

    def _vector(self, vec, form, bc_rows_zero):
        self.base._vector(vec, form, bc_rows_zero)

    def set_borders(self, v: tuple, w: tuple) -> None:
        """Bordering vectors b (~ left null vector w) and c (~ right null vector v), each (Vec, array)."""
        def unit(pair):
            vec, arr = pair[0].copy(), np.array(pair[1], dtype=float)
            size = np.sqrt(vec.dot(vec) + arr @ arr)
            vec.scale(1.0 / size)
            return vec, arr / size
        self.border_c, self.border_b = unit(v), unit(w)

    # -- assembly -----------------------------------------------------------------------------
    def _bsolve(self, transpose: bool, cols, rows, D, f, g, Z=None):
        """[J B; C^T D] [x; y] = [f; g] (J^T with transpose): block elimination, or dense for tiny systems.

        On a fold curve J itself is singular to round-off; block elimination copes when the
        field has many dofs (the computed pivots are not zero), a one-dof field needs the dense solve.
        """
        if not self.base.dense:
            return block_solve(self._JT if transpose else self._J, cols, rows, D, f, g, Z=Z)
        J = self.base._J.T if transpose else self.base._J
        n, k = J.shape[0], len(cols)
        M = np.zeros((n + k, n + k))
        M[:n, :n] = J
        for j, col in enumerate(cols):
            M[:n, n + j] = col.getArray(readonly=True)[:n]
        for i, row in enumerate(rows):
            M[n + i, :n] = row.getArray(readonly=True)[:n]
        M[n:, n:] = D
        y = np.linalg.solve(M, np.concatenate([f.getArray(readonly=True)[:n], g]))
        x = f.duplicate()
        x.getArray()[:n] = y[:n]
        x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        self.base.counts["solve"] += 1
        return x, y[n:]

    def _J(self, rhs, out):
        return self.base._solve(rhs, out)

    def _JT(self, rhs, out):
        self.base.ksp.solveTranspose(rhs, out)
        self.base.counts["solve"] += 1
        return out

    def residual(self) -> None:
        """F, G at the loaded state, J factorised there, and sigma from the bordered null-vector system."""
        base = self.base
        base.residual()
        base.jacobian()
        m0 = self.m0
        (bu, bs), (cu, cs) = self.border_b, self.border_c
        Zs = None if base.dense else base._columns()[:m0]
        # [A b; c^T 0][v; sigma] = [0; 1] with A = [[J, F_s], [G_u^T, G_s]]
        D = np.zeros((m0 + 1, m0 + 1))
        D[:m0, :m0] = base.D[:, :m0]
        D[:m0, m0] = bs
        D[m0, :m0] = cs
        zero = self.b.duplicate()
        zero.set(0.0)
        Z = None if base.dense else [*Zs, self._J(bu, bu.duplicate())]
        v, y = self._bsolve(False, [*base.cols[:m0], bu], [*base.G_u, cu], D, zero, np.append(np.zeros(m0), 1.0), Z=Z)
        self.v = (v, y[:m0])
        self.sigma = y[m0]
        # [A^T c; b^T 0][w; sigma'] = [0; 1]: transposed blocks, J^T solves
        w, yw = self._bsolve(True, [*base.G_u, cu], [*base.cols[:m0], bu], D.T, zero, np.append(np.zeros(m0), 1.0))
        self.w = (w, yw[:m0])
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
        self._vector(self.sigma_u, self.Q_u, True)
        self.sigma_u.scale(-1.0)
        self.sigma_s = np.array([-self._scalar(form) for form in self.Q_s])
        self.sigma_free = -self._scalar(self.Q_free)
        self.sigma_mu = -self._scalar(self.Q_mu)
        self._vector(self.col_mu, self.F_mu, True)
        self.D_mu = np.array([self._scalar(form) for form in self.G_mu])

    def accepted(self) -> None:
        """At an accepted point: the new null vectors become the bordering vectors."""
        self.set_borders(self.v, self.w)

    def cusp_test(self) -> float:
        """-dsigma/d(u, s) along the null vector v: w^T A_uu[v, v], zero at a cusp."""
        v, v_s = self.v
        return self.sigma_u.dot(v) + float(self.sigma_s @ v_s)

    def solve(self, row: State | None, f, g, h: float = 0.0, with_parameter: bool = True, refine=None) -> State:
        """The Newton/tangent system of (F, G, sigma, arclength) in (u, s, lambda, mu)."""
        base, m0 = self.base, self.m0
        Z = None if base.dense else [*base._columns(), self._J(self.col_mu, self.col_mu.duplicate())]
        cols = [*base.cols, self.col_mu]
        row_u = row.u.copy()
        row_u.scale(self.weight)
        rows = [*base.G_u, self.sigma_u, row_u]
        k = m0 + 2
        D = np.zeros((k, k))
        D[:m0, : m0 + 1] = base.D
        D[:m0, m0 + 1] = self.D_mu
        D[m0, :m0] = self.sigma_s
        D[m0, m0] = self.sigma_free
        D[m0, m0 + 1] = self.sigma_mu
        D[m0 + 1, : m0 + 1] = row.s
        D[m0 + 1, m0 + 1] = row.p
        x, y = self._bsolve(False, cols, rows, D, f, np.append(g, h), Z=Z)
        return State(x, y[: m0 + 1], y[m0 + 1])

    def destroy(self) -> None:
        self.base.destroy()


def Cusp(kind: str = "cusp", noise: float = 1e-8) -> TestFunction:
    return TestFunction(kind, lambda system, state, t: system.cusp_test(), "w.A_uu[v,v]", noise)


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
    lo, hi = float(min(bounds)), float(max(bounds))
    mu0 = problem.get_parameter(parameter)
    if not lo <= mu0 <= hi:
        raise InputError(f"start value {parameter} = {mu0:g} outside the fold-curve range [{lo:g}, {hi:g}]")
    system = FoldSystem(problem, fold.parameter, parameter, settings.prefix, settings.field_weight)
    x = State(fold.state.u.copy(), np.append(fold.state.s, fold.state.p), mu0)
    t = fold.tangent  # at a fold the tangent is the null vector of A (its parameter part vanishes)
    system.set_borders((t.u, t.s), (t.u, t.s))
    system.load(x)
    writer = JsonLines(stream)
    branch = Branch(parameter)
    try:
        run(system, branch, (lo, hi), settings, list(events if events is not None else [Cusp()]), writer, False)
    finally:
        branch.counts, branch.seconds = dict(system.counts), dict(system.seconds)
        writer.write({"type": "end", "stop_reason": branch.stop_reason or "error", "points": len(branch.points)})
        writer.close()
        system.destroy()
    return branch
