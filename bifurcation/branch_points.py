"""Branch points: where eigenvalues of the bordered Jacobian cross zero along a branch.

Between two accepted points whose unstable counts differ (c_lo and c_hi), the crossing is
located on the arclength from the first point (the corrector of `events.locate`, Illinois
regula falsi) with the test function

    g(s) = max{Re lambda <= 0}  where the count is c_lo or less,
           min{Re lambda > 0}   where it is more,

which is the crossing eigenvalue itself on both sides of the crossing, negative on the c_lo side
and positive on the other. Counting eigenvalues across zero, unlike the sign of a determinant,
also sees a double eigenvalue crossing (a disk's first mode): the count jumps by two.

At the located point:

* multiplicity: the number of computed eigenvalues within `cluster` x (median |lambda|) of
  zero, and at least the jump of the count;
* kind: `fold` where the parameter turns between the two points (an eigenvalue crosses zero at a
  fold too: the count changes there without a new branch); otherwise `pitchfork` where the quadratic coefficient of the bifurcation equation,
  a = <w, D^2(F, G)[v, v]> (v the critical mode, w the left null vector), vanishes: a symmetry of
  the problem maps v to -v (the reflection of an interval for cos(pi x/L), a rotation by pi for a
  disk's m = 1 modes); `branch_point` (transcritical) otherwise. |a| is compared with
  |w| |D^2(F, G)[v, v]|, and below `PITCHFORK_TOLERANCE` of it counts as zero (a state next to a branch point is symmetric only
  to about round-off/|lambda|, which puts ~1e-6 into a; a transcritical point has a of order one).
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from bifurcation import _compat
from bifurcation.eigen import Mode, Stability, StabilitySolver, second_variation_forms
from bifurcation.errors import ConvergenceError
from bifurcation.newton import assemble_into, correct, global_scalar, solving_every_step

__all__ = ["BranchPoint", "locate_branch_point", "PITCHFORK_TOLERANCE"]

log = logging.getLogger(__name__)
PITCHFORK_TOLERANCE = 1e-3
CROSSING_BAND = 1e-6  # relative to the largest computed |lambda|: see _crossing_value


@dataclass
class BranchPoint:
    """A located branch point: where, its kind and kernel, the eigenvalues there."""

    kind: str
    index: int  # the accepted point before it
    parameter: str
    value: float
    record: dict
    multiplicity: int
    eigenvalues: np.ndarray
    quadratic_coefficient: float  # relative |a|, see the module's doc
    count_before: int
    count_after: int
    iterations: int
    modes: list[Mode] = field(default_factory=list)
    state: object = None
    tangent: object = None

    def as_record(self) -> dict:
        return {"kind": self.kind, "continued": self.parameter, "value": self.value, "after_point": self.index,
                "multiplicity": self.multiplicity, "n_unstable_before": self.count_before,
                "n_unstable_after": self.count_after, "quadratic_coefficient": self.quadratic_coefficient,
                "eigenvalues_re": [float(v.real) for v in self.eigenvalues], "iterations": self.iterations,
                **self.record}

    @classmethod
    def from_record(cls, record: dict) -> "BranchPoint":
        """The branch point of `as_record()` (without its modes and states): how checkpoints restore it."""
        where = {key: record[key] for key in ("parameters", "scalars", "functionals", "observables", "parameter_error")}
        return cls(record["kind"], record["after_point"], record["continued"], record["value"], where,
                   record["multiplicity"], np.array(record["eigenvalues_re"]), record["quadratic_coefficient"],
                   record["n_unstable_before"], record["n_unstable_after"], record["iterations"])

    def destroy(self) -> None:
        for mode in self.modes:
            mode.destroy()


def _crossing_value(stability: Stability, c_lo: int, band: float) -> float:
    """The crossing eigenvalue: the largest one below the band around zero where the count is c_lo
    or less, the smallest one above it where the count is larger. Within the band (next to the
    crossing) the exact inertia count and the computed eigenvalue may disagree on the sign of the
    crossing eigenvalue: it is taken from either side, so that the value stays that eigenvalue."""
    values = stability.eigenvalues.real
    if stability.n_unstable <= c_lo:
        stable = values[values <= band]
        return float(stable.max()) if stable.size else -math.inf
    unstable = values[values > -band]
    return float(unstable.min()) if unstable.size else math.inf


def _overlap(before: Stability, after: Stability) -> bool:
    """Whether the counts that the two ends allow, n_unstable up to n_unstable + n_marginal, overlap."""
    if not (before.n_marginal or after.n_marginal):
        return False
    return max(before.n_unstable, after.n_unstable) <= min(before.n_unstable + before.n_marginal,
                                                           after.n_unstable + after.n_marginal)


def locate_branch_point(system, solver: StabilitySolver, x, t, y, before: Stability, after: Stability,
                        index: int, tolerance: float, newton: dict, keep: bool = False) -> BranchPoint:
    """Locate the crossing between the accepted points x (tangent t, stability `before`) and y
    (`after`); returns the BranchPoint, its critical modes kept.

    Newton cannot be asked to converge at the branch point itself: there the bordered Jacobian is
    singular along the critical mode, and within a distance d of it the bifurcating branch lies
    only sqrt(d) away along that mode, where the corrector may land. The crossing is therefore
    bracketed by corrected states at least `bracket` apart on the arclength (regula falsi on the
    crossing eigenvalue), and the branch point is their secant interpolation: the crossing
    eigenvalue and the state are smooth along the branch, so its error is O(bracket^2), and the
    difference between linear and quadratic interpolation of the parameter estimates it.

    Raises ConvergenceError (continuation then reports the change as unlocated, and goes on) where
    the change may be an eigenvalue entering or leaving the band below the resolution floor
    rather than crossing zero: the ranges [n_unstable, n_unstable + n_marginal] of the two ends
    overlap. An eigenvalue that decays below the floor along a branch (the front interaction of a
    multi-front state) so leaves one such report, not a located branch point, and while it
    wanders within the floor the count does not change at all."""
    if _overlap(before, after):
        raise ConvergenceError(f"the unstable count changes from {before.n_unstable} (+{before.n_marginal} marginal) "
                               f"to {after.n_unstable} (+{after.n_marginal} marginal): an eigenvalue within the "
                               f"resolution floor (<= {max(before.floor, after.floor):.2g}), no resolved crossing")
    c_lo = min(before.n_unstable, after.n_unstable)
    zero = lambda stability: CROSSING_BAND * stability.window
    base = system.dot(t, x)

    def evaluate(s, a, b):
        """(s, crossing value, state) corrected at arclength s, from the secant guess through a and b."""
        weight = (s - a[0]) / (b[0] - a[0])
        guess = a[2].copy().scale(1.0 - weight).axpy(weight, b[2])
        result = correct(system, guess, t, base + s, **solving_every_step(newton))
        guess.destroy()
        if not result.converged:
            # where the branch bends strongly between x and y the chord strays from it; the tangent
            # predictor from x is the one the accepted step converged from; next to the singular
            # point Newton converges only linearly, its first steps may grow: let it run longer
            result.state.destroy()
            guess = x.copy().axpy(s, t)
            result = correct(system, guess, t, base + s,
                             **solving_every_step(newton, max_iterations=40, divergence_factor=20.0))
            guess.destroy()
        if not result.converged:
            raise ConvergenceError(f"branch point location at {system.parameter} = {result.state.p:.12g}: {result.reason}")
        stability = solver.compute()
        return s, _crossing_value(stability, c_lo, zero(stability)), result.state

    a = (0.0, _crossing_value(before, c_lo, zero(before)), x.copy())
    b = (system.dot(t, y) - base, _crossing_value(after, c_lo, zero(after)), y.copy())
    bracket = math.sqrt(tolerance) * max(1.0, abs(b[0] - a[0]))
    history = [a, b]
    iterations = 0
    while abs(b[0] - a[0]) > bracket and iterations < 60:
        iterations += 1
        s = b[0] - b[1] * (b[0] - a[0]) / (b[1] - a[1]) if np.isfinite(a[1] + b[1]) and b[1] != a[1] else 0.5 * (a[0] + b[0])
        lo, hi = min(a[0], b[0]), max(a[0], b[0])
        margin = min(0.5 * bracket, 0.25 * (hi - lo))
        s = min(max(s, lo + margin), hi - margin)  # keep every corrector a bracket away from the crossing
        point = evaluate(s, a, b)
        history.append(point)
        value = point[1]
        if (value > 0) == (b[1] > 0):
            b = point
            a = (a[0], 0.5 * a[1], a[2])  # Illinois: halve the value at the end that stays
        else:
            a, b = b, point
    if len(history) < 3:
        # bracketed at once: a third point, a bracket beyond the end with the lower count, estimates
        # the error (beyond the other end a second eigenvalue may already have crossed, and the
        # crossing value would follow that one)
        ends = sorted([a, b], key=lambda item: item[0])
        low_first = before.n_unstable == c_lo
        history.append(evaluate(ends[0][0] - bracket if low_first else ends[1][0] + bracket, *ends))
    (sa, fa, xa), (sb, fb, xb) = sorted([a, b], key=lambda item: item[0])
    fa, fb = (_true_value(history, sa), _true_value(history, sb))
    if not (math.isfinite(fa) and math.isfinite(fb) and fa != fb):
        raise ConvergenceError(f"branch point location at {system.parameter} = {xa.p:.12g}: the crossing eigenvalue "
                               f"does not change sign across the bracket ({fa:.3g}, {fb:.3g})")
    weight = fa / (fa - fb)
    state = xa.copy().scale(1.0 - weight).axpy(weight, xb)
    error = _interpolation_error(history, sa + weight * (sb - sa), state.p)
    system.load(state)
    stability = solver.compute(keep_modes=True)
    magnitudes = np.abs(stability.eigenvalues)
    near = magnitudes <= solver.settings.cluster * float(np.median(magnitudes))
    multiplicity = max(int(near.sum()), abs(after.n_unstable - before.n_unstable), 1)
    order = list(np.argsort(magnitudes, kind="stable")[:multiplicity])
    critical = [stability.modes[i] for i in order]
    for i, mode in enumerate(stability.modes):
        if i not in order:
            mode.destroy()
    coefficient = quadratic_coefficient(system, solver, critical[0])
    if (state.p - x.p) * (y.p - state.p) < 0:  # the parameter turns between x and y
        kind = "fold"
    else:
        kind = "pitchfork" if coefficient < PITCHFORK_TOLERANCE else "branch_point"
    from bifurcation.continuation import point_record

    record = point_record(system, state)
    record["parameter_error"] = error if math.isfinite(error) else None  # None: too few points to estimate it
    point = BranchPoint(kind, index, system.parameter, state.p, record, multiplicity, stability.eigenvalues,
                        coefficient, before.n_unstable, after.n_unstable, iterations, critical,
                        state if keep else None, t.copy() if keep else None)
    log.info("%s at %s = %.12g (+- %.1e; multiplicity %d, unstable %d -> %d)", kind, system.parameter, state.p, error,
             multiplicity, before.n_unstable, after.n_unstable)
    return point


def _true_value(history, s):
    """The crossing value evaluated at arclength s (not an Illinois-halved copy)."""
    return next(value for position, value, _ in reversed(history) if position == s)


def _interpolation_error(history, s_star, p_linear):
    """|linear - quadratic| interpolation of the parameter at s_star through the three points nearest it."""
    nearest = sorted(history, key=lambda item: abs(item[0] - s_star))[:3]
    if len(nearest) < 3:
        return math.nan
    s = np.array([item[0] for item in nearest])
    p = np.array([item[2].p for item in nearest])
    values = np.array([item[1] for item in nearest])
    if not np.all(np.isfinite(values)) or len(set(s)) < 3:
        return math.nan
    # s*(lambda) by quadratic inverse interpolation, then p there by the quadratic through (s, p)
    s_quadratic = float(np.polyval(np.polyfit(values, s, 2), 0.0))
    p_quadratic = float(np.polyval(np.polyfit(s, p, 2), s_quadratic))
    return abs(p_quadratic - p_linear)


def quadratic_coefficient(system, solver: StabilitySolver, mode: Mode) -> float:
    """|<w, D^2(F, G)[v, v]>| / (|w| |D^2(F, G)[v, v]|) at the loaded state, v = mode, w the left null vector."""
    problem = system.problem
    phi, phi_s, F2, G2 = second_variation_forms(problem)
    mode.u.copy(_compat.petsc_vector(phi))
    _compat.scatter_forward(phi)
    for constant, value in zip(phi_s, mode.s):
        constant.value = value
    w_u, w_s = solver.left_null_vector(mode)
    q = solver.b.duplicate()
    assemble_into(problem, q, F2, True)
    g2 = np.array([global_scalar(problem, form) for form in G2])
    a = q.dot(w_u) + float(g2 @ w_s)
    size = q.norm() * w_u.norm() + float(np.abs(g2) @ np.abs(w_s))
    q.destroy()
    w_u.destroy()
    return abs(a) / size if size > 0 else 0.0
