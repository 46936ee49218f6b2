"""Events along a branch: test functions whose sign changes between accepted points, located.

A test function maps (system, state, tangent) to a float. The built-in ones:

* `Fold()`: the parameter component of the unit tangent, zero at a fold (limit point);
* `Extremum(g)`: dg/ds along the branch, zero at an extremum of the functional g;
* `SensitivityZero(g, q)`: dg/dq at fixed continued parameter, zero where g is stationary in
  another parameter q (e.g. the spinodal dp/df = 0 on a branch continued in Gamma);
* `Crossing(c)`: the continued parameter minus c, located by one corrector solve with the
  parameter fixed at c (sampling a branch or a curve on a grid of parameter values).

Any other sign change between two accepted points is located on the arclength s from the first point
(the same pseudo-arclength corrector, with the first point's tangent) by the Illinois variant of
regula falsi, until the parameter changes by less than `tolerance` between iterates and the
arclength by less than sqrt(tolerance): at a fold p(s) - p* ~ (s - s*)^2, so both criteria
together bound the error in the parameter by about `tolerance`.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from bifurcation.errors import ConvergenceError
from bifurcation.newton import LinearSystem, State, correct, solving_every_step

__all__ = ["TestFunction", "Crossing", "Fold", "Extremum", "SensitivityZero", "Event", "functional_value",
           "functional_derivative", "tangent", "locate"]

log = logging.getLogger(__name__)


def functional_value(system: LinearSystem, name: str) -> float:
    """The functional `name` at the loaded state (global)."""
    value = system.problem.functional_forms(name)[0]
    return system.scalar(value)


def functional_derivative(system: LinearSystem, name: str, direction: State, parameter: str | None = None) -> float:
    """Directional derivative of functional `name` at the loaded state along (du, ds, dp).

    dp multiplies the derivative in `parameter` (default: the continued parameter).
    """
    _, g_u, g_s, g_p = system.problem.functional_forms(name)
    total = 0.0
    if g_u is not None:
        vec = system.b.duplicate()
        system.vector(vec, g_u, False)
        total += vec.dot(direction.u)
        vec.destroy()
    total += sum(system.scalar(form) * ds for form, ds in zip(g_s, direction.s))
    total += system.scalar(g_p[parameter or system.parameter]) * direction.p
    return total


def tangent(system: LinearSystem, orientation: State) -> State:
    """Unit tangent of the branch at the factorised state, with <tangent, orientation> > 0."""
    zero = system.b.duplicate()
    zero.set(0.0)
    t = system.solve(orientation, zero, np.zeros(system.m), 1.0)
    return t.scale(1.0 / system.norm(t))


@dataclass(frozen=True)
class TestFunction:
    """kind names the event; evaluate(system, state, tangent) -> float; a sign change between two
    points counts only if both values exceed `noise` times the largest |value| seen on the branch
    (a test function that decays into round-off, e.g. a fold curve running into a singular limit,
    would otherwise change sign at random). `crossing`: set where the test is the continued
    parameter minus this value (`Crossing`), which `locate` then solves for directly."""

    kind: str
    evaluate: Callable[[LinearSystem, State, State], float] = field(compare=False)
    name: str = ""
    noise: float = 0.0
    crossing: float | None = None


def Crossing(value: float, kind: str = "crossing") -> TestFunction:
    """The continued parameter passing `value`: located by one corrector solve with the parameter
    fixed there (the Newton system's last row picks the parameter), where regula falsi on the
    arclength would take three or more."""
    return TestFunction(kind, lambda system, state, t: state.p - value, f"parameter - {value!r}", crossing=value)


def Fold(kind: str = "fold") -> TestFunction:
    return TestFunction(kind, lambda system, state, t: t.p, "tangent_parameter")


def Extremum(functional: str, kind: str = "extremum") -> TestFunction:
    return TestFunction(kind, lambda system, state, t: functional_derivative(system, functional, t), f"d{functional}/ds")


def SensitivityZero(functional: str, parameter: str, kind: str) -> TestFunction:
    def evaluate(system, state, t):
        w = system.parameter_sensitivity(parameter)
        w.p = 1.0
        value = functional_derivative(system, functional, w, parameter=parameter)
        w.destroy()
        return value

    return TestFunction(kind, evaluate, f"d{functional}/d{parameter}")


@dataclass
class Event:
    """A located event: its kind, the test function, where (index of the point before it), the state there."""

    kind: str
    test: str
    index: int
    parameter: str
    value: float  # the continued parameter at the event
    record: dict  # parameters, scalars, functionals there
    iterations: int  # corrector solves spent locating it
    state: State | None = None
    tangent: State | None = None


def locate(system: LinearSystem, start: State, start_tangent: State, step: float, test: TestFunction,
           f_start: float, f_end: float, tolerance: float = 1e-10, max_iterations: int = 60,
           newton: dict | None = None) -> tuple[State, State, int]:
    """Zero of the test function on the arclength s in (0, step) from `start`; returns (state, tangent, solves)."""
    newton = newton or {}
    if test.crossing is not None:
        return _crossing(system, start, start_tangent, step, test, f_start, f_end, newton)
    base = system.dot(start_tangent, start)

    def at(s):
        guess = start.copy().axpy(s, start_tangent)
        result = correct(system, guess, start_tangent, base + s, **solving_every_step(newton))
        guess.destroy()
        if not result.converged:
            raise ConvergenceError(f"event location ({test.kind}) at arclength {s:.6g}: {result.reason}")
        t = tangent(system, start_tangent)
        return result.state, t, test.evaluate(system, result.state, t)

    a, fa, b, fb = 0.0, f_start, step, f_end
    best = None
    previous_s, previous_p = None, None
    for iteration in range(1, max_iterations + 1):
        s = b - fb * (b - a) / (fb - fa) if fb != fa else 0.5 * (a + b)
        if not (min(a, b) < s < max(a, b)):
            s = 0.5 * (a + b)
        state, t, value = at(s)
        if best is not None:
            best[0].destroy()
        best = (state, t)
        converged = value == 0.0
        if previous_s is not None:
            converged |= abs(state.p - previous_p) <= tolerance and abs(s - previous_s) <= math.sqrt(tolerance) * max(1.0, abs(step))
        converged |= abs(b - a) <= tolerance * max(1.0, abs(step))
        if converged:
            return state, t, iteration
        previous_s, previous_p = s, state.p
        if value * fb < 0:
            a, fa = b, fb
            b, fb = s, value
        else:
            b, fb = s, value
            fa *= 0.5  # Illinois: halve the value at the end that stays
    raise ConvergenceError(f"event location ({test.kind}) did not converge in {max_iterations} iterations near "
                           f"{system.parameter} = {best[0].p:.12g}")


def _crossing(system, start: State, start_tangent: State, step: float, test: TestFunction, f_start: float,
              f_end: float, newton: dict) -> tuple[State, State, int]:
    """The point where the continued parameter equals test.crossing: Newton with that parameter
    fixed, from the secant guess on the arclength; returns (state, tangent, 1)."""
    guess = start.copy().axpy(step * f_start / (f_start - f_end), start_tangent)
    row = system.zero_state()
    row.p = 1.0
    result = correct(system, guess, row, test.crossing, **solving_every_step(newton))
    guess.destroy()
    row.destroy()
    if not result.converged:
        raise ConvergenceError(f"event location ({test.kind}) at {system.parameter} = {test.crossing!r}: {result.reason}")
    return result.state, tangent(system, start_tangent), 1
