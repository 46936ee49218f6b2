"""Deflation: new solutions of F = 0, G = 0 at a fixed parameter, away from the known ones, and
deflated continuation (Farrell, Birkisson & Funke, SIAM J. Sci. Comput. 37, 2015; defcon).

With the known solutions r_1 .. r_k, Newton is run on the deflated residual

    M(x) (F, G)(x),    M(x) = prod_i ( 1/|x - r_i|^p + shift ),

whose roots are those of (F, G) less the r_i (M blows up at each r_i, so they stop being roots).
The norm is the weighted one of continuation (`newton.LinearSystem.dot`, the field averaged over
its dofs), so distances do not grow with the mesh. The deflated Newton step needs no new linear
algebra: with d the ordinary step, J d = -(F, G), the step of M (F, G) is

    delta = d / (1 - grad(M).d / M),    grad(M).d / M = -p sum_i |x - r_i|^(-p-2) <x - r_i, d> / (|x - r_i|^-p + shift),

so every solve is the engine's bordered solve at fixed parameter, and deflation works with
whatever strategy that solve uses. A solution is accepted when the ordinary step d (the one
that measures the distance to a root of F itself) and the scaled residual are below their
tolerances, and only if it is farther than `distinct` from every known solution.

Deflated continuation steps through parameter values: at each one it first continues every
known branch from its last state (deflating the solutions already found at that value, so that
two branches cannot land on one solution), then searches for new solutions from each solution of
the previous value, deflating all found so far; each new one starts a branch.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from bifurcation.errors import InputError
from bifurcation.newton import LinearSystem, State

__all__ = ["DeflationSettings", "DeflationResult", "DeflatedBranch", "deflated_newton", "find_solutions",
           "deflated_continuation"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DeflationSettings:
    """Every setting of deflation, with its default.

    power, shift     p and the shift of the deflation operator M (defcon's defaults 2 and 1)
    max_iterations   deflated Newton iterations before a search from one guess gives up
    tolerance        converged when the ordinary Newton step is below tolerance (1 + |x|) and the
                     scaled residual (as for the corrector, `newton.correct`) below residual_tolerance
    max_step         the deflated step is scaled down to at most this (weighted norm; None: no cap)
    distinct         a solution within this distance (relative to 1 + |x|) of a known one is that one
    divergence       a search that moves farther than divergence (1 + |guess|) from its guess has
                     diverged (it heads for overflow, where the solves fail slowly)
    max_searches     new solutions tried from one guess (each found one is deflated and the search
                     repeated from the same guess until it fails)
    prefix           PETSc options prefix of the Newton solves
    """

    power: float = 2.0
    shift: float = 1.0
    max_iterations: int = 100
    tolerance: float = 1e-10
    residual_tolerance: float = 1e-10
    max_step: float | None = None
    distinct: float = 1e-6
    divergence: float = 1e3
    max_searches: int = 8
    prefix: str = "bif_deflation_"

    def __post_init__(self):
        for name in ("power", "tolerance", "residual_tolerance", "distinct", "divergence"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise InputError(f"deflation setting {name} = {value!r} must be a positive number")
        if not (np.isfinite(self.shift) and self.shift >= 0):
            raise InputError(f"deflation setting shift = {self.shift!r} must be a number >= 0")
        if self.max_step is not None and not (np.isfinite(self.max_step) and self.max_step > 0):
            raise InputError(f"deflation setting max_step = {self.max_step!r} must be a positive number or None")
        for name in ("max_iterations", "max_searches"):
            if int(getattr(self, name)) < 1:
                raise InputError(f"deflation setting {name} must be a positive integer")


@dataclass
class DeflationResult:
    state: State
    iterations: int
    converged: bool
    reason: str = ""


def _difference(a: State, b: State) -> State:
    return a.copy().axpy(-1.0, b)


def deflated_newton(system: LinearSystem, guess: State, known: Sequence[State],
                    settings: DeflationSettings = DeflationSettings()) -> DeflationResult:
    """Newton on M (F, G) = 0 at the parameter value of `guess`, from `guess` (not modified)."""
    p, shift = settings.power, settings.shift
    x = guess.copy()
    reach = settings.divergence * (1.0 + system.norm(guess))
    for iteration in range(1, settings.max_iterations + 1):
        if _distance(system, x, guess) > reach:
            return DeflationResult(x, iteration, False, f"diverged (farther than {reach:.3g} from the guess)")
        system.load(x)
        system.residual()
        system.jacobian()
        f = system.b.copy()
        f.scale(-1.0)
        try:
            d = system.solve(None, f, -system.G, with_parameter=False)
        except np.linalg.LinAlgError as error:
            return DeflationResult(x, iteration, False, str(error))
        finally:
            f.destroy()
        size = system.norm(d)
        if not math.isfinite(size):
            d.destroy()
            return DeflationResult(x, iteration, False, "non-finite Newton step")
        converged = size <= settings.tolerance * (1.0 + system.norm(x))
        if converged and system.scaled_residual() <= settings.residual_tolerance:
            d.destroy()
            near = [r for r in known if _distance(system, x, r) <= settings.distinct * (1.0 + system.norm(x))]
            if near:
                return DeflationResult(x, iteration, False, "converged to a known solution")
            return DeflationResult(x, iteration, True)
        eta = 0.0
        for root in known:
            offset = _difference(x, root)
            distance = system.norm(offset)
            if distance == 0:
                offset.destroy()
                d.destroy()
                return DeflationResult(x, iteration, False, "at a known solution")
            eta -= p * distance ** (-p - 2) * system.dot(offset, d) / (distance ** (-p) + shift)
            offset.destroy()
        if not (math.isfinite(eta) and abs(1.0 - eta) > 1e-12):
            d.destroy()
            return DeflationResult(x, iteration, False, f"deflation operator singular along the step ({1 - eta:.3g})")
        scale = 1.0 / (1.0 - eta)
        if settings.max_step is not None and scale * size > settings.max_step:
            scale = settings.max_step / size
        x.axpy(scale, d)
        d.destroy()
    return DeflationResult(x, settings.max_iterations, False,
                           f"no convergence in {settings.max_iterations} deflated Newton iterations")


def _distance(system: LinearSystem, a: State, b: State) -> float:
    offset = _difference(a, b)
    try:
        return system.norm(offset)
    finally:
        offset.destroy()


def find_solutions(system: LinearSystem, guesses: Sequence[State], known: list[State],
                   settings: DeflationSettings = DeflationSettings()) -> list[State]:
    """New solutions from each guess (at its parameter value), each deflated once found; `known`
    is extended with them. Returns the new ones, in the order found."""
    found = []
    for guess in guesses:
        for _ in range(settings.max_searches):
            result = deflated_newton(system, guess, known, settings)
            if not result.converged:
                log.debug("deflated search at %s = %.10g stops: %s", system.parameter, guess.p, result.reason)
                result.state.destroy()
                break
            log.info("deflation: a new solution at %s = %.10g after %d iterations", system.parameter, guess.p,
                     result.iterations)
            known.append(result.state)
            found.append(result.state)
    return found


@dataclass
class DeflatedBranch:
    """One branch of deflated continuation: a solution per parameter value, until it is lost."""

    parameter: str
    values: list[float] = field(default_factory=list)
    states: list[State] = field(default_factory=list, repr=False)
    records: list[dict] = field(default_factory=list)  # parameters, scalars, functionals, observables

    def destroy(self) -> None:
        for state in self.states:
            state.destroy()
        self.states = []


def deflated_continuation(problem, parameter: str, values: Sequence[float], guesses: Sequence[State] = (),
                          settings: DeflationSettings = DeflationSettings(), field_weight: float = 1.0
                          ) -> list[DeflatedBranch]:
    """Every solution found by deflation at each of `values` (in order), grouped into branches.

    At values[0] the search starts from `guesses` (default: the problem's loaded state); each
    State's own parameter entry is ignored. A branch that cannot be continued to the next value
    ends there (a fold in between, or the solution's disappearance), and solutions met later
    start new branches."""
    from bifurcation.continuation import point_record

    if len(values) == 0:
        raise InputError("deflated continuation needs at least one parameter value")
    system = LinearSystem(problem, parameter, settings.prefix, field_weight)
    branches: list[DeflatedBranch] = []
    previous: list[State] = []
    try:
        starts = [g.copy() for g in guesses] if guesses else [system.state()]
        for index, value in enumerate(values):
            value = float(value)
            here: list[State] = []
            for branch in branches:
                if branch.values and branch.values[-1] == values[index - 1] and index > 0:
                    guess = branch.states[-1].copy()
                    guess.p = value
                    result = deflated_newton(system, guess, here, settings)
                    guess.destroy()
                    if result.converged:
                        _append(system, branch, result.state, point_record)
                        here.append(result.state)
                    else:
                        log.info("deflated continuation: a branch ends before %s = %.10g (%s)", parameter, value,
                                 result.reason)
                        result.state.destroy()
            seeds = [seed.copy() for seed in (starts if index == 0 else previous)]
            for seed in seeds:
                seed.p = value
            for state in find_solutions(system, seeds, here, settings):
                branch = DeflatedBranch(parameter)
                _append(system, branch, state, point_record)
                branches.append(branch)
            for seed in seeds:
                seed.destroy()
            previous = here
            log.info("deflated continuation: %d solution(s) at %s = %.10g", len(here), parameter, value)
        for start in starts:
            start.destroy()
    finally:
        system.destroy()
    return branches


def _append(system, branch: DeflatedBranch, state: State, point_record) -> None:
    branch.values.append(state.p)
    branch.states.append(state)
    branch.records.append(point_record(system, state))
