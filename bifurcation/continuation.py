"""Pseudo-arclength continuation of F(u, s; p) = 0, G(u, s; p) = 0 in one parameter p.

Each step predicts along the unit tangent t (weighted inner product, see `newton.LinearSystem`),
x_pred = x + h t, and corrects with Newton on the system extended by the arclength equation
<t, x - x_pred> = 0. The tangent at the new point solves the same bordered Jacobian with the
old tangent as last row, which keeps the orientation. The step h grows after easy steps, halves
after failures, and a step below `min_step` stops the run with `ConvergenceError` (the points
found so far are already streamed). Accepted points are written one JSON object per line,
flushed and synced, as they are found.
"""
from __future__ import annotations

import logging
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from bifurcation import io
from bifurcation.errors import ConvergenceError, InputError
from bifurcation.events import Event, TestFunction, functional_value, locate, tangent
from bifurcation.linear_solvers import LinearSolverSettings
from bifurcation.newton import LinearSystem, NewtonResult, State, correct
from bifurcation.problem import BifurcationProblem

__all__ = ["ContinuationSettings", "Point", "Branch", "JsonLines", "continuation", "point_record", "run"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ContinuationSettings:
    """Every setting of a continuation run, with its default.

    step            initial arclength step (weighted norm: field dofs count 1/N each)
    min_step        below this the run stops with ConvergenceError
    max_step        the step never grows beyond this
    grow, shrink    step factors after an easy step / a failed step
    easy_iterations a step converged in at most this many Newton iterations is easy (the
                    next step grows); hard_iterations: at least this many, and the next shrinks
    max_steps       stop after this many accepted points (after the first)
    direction       +1 or -1: the initial sign of dp/ds
    newton_max_iterations, newton_step_tolerance, newton_residual_tolerance   corrector:
                    converged when the weighted Newton step < step tolerance (1 + |x|) and the
                    scaled residual (`newton.Assembler.scaled_residual`) < residual tolerance
                    (default 1e-10; round-off leaves ~1e-15); fail after max iterations
    field_weight    weight of the (dof-averaged) field against scalars and parameter
    event_tolerance located events are accurate to this in the parameter
    prefix          PETSc options prefix of the corrector's KSP
    linear_solver   how bordered systems are solved (`linear_solvers.LinearSolverSettings`:
                    strategy "direct" by default, "bordering" or "krylov")
    """

    step: float = 0.05
    min_step: float = 1e-7
    max_step: float = 0.5
    grow: float = 1.5
    shrink: float = 0.5
    easy_iterations: int = 3
    hard_iterations: int = 6
    max_steps: int = 200
    direction: int = 1
    newton_max_iterations: int = 10
    newton_step_tolerance: float = 1e-10
    field_weight: float = 1.0
    event_tolerance: float = 1e-10
    prefix: str = "bif_corrector_"
    newton_residual_tolerance: float = 1e-10
    linear_solver: LinearSolverSettings = LinearSolverSettings()

    def __post_init__(self):
        positive = {"step": self.step, "min_step": self.min_step, "max_step": self.max_step,
                    "newton_step_tolerance": self.newton_step_tolerance, "event_tolerance": self.event_tolerance,
                    "field_weight": self.field_weight, "newton_residual_tolerance": self.newton_residual_tolerance}
        for name, value in positive.items():
            if not (np.isfinite(value) and value > 0):
                raise InputError(f"continuation setting {name} = {value!r} must be a positive number")
        if not self.min_step <= self.step <= self.max_step:
            raise InputError(f"continuation step {self.step} must lie in [min_step, max_step] = [{self.min_step}, {self.max_step}]")
        if not (self.grow >= 1 and 0 < self.shrink < 1):
            raise InputError(f"continuation grow = {self.grow} must be >= 1 and shrink = {self.shrink} in (0, 1)")
        if self.direction not in (1, -1):
            raise InputError(f"continuation direction = {self.direction!r} must be +1 or -1")
        for name in ("easy_iterations", "hard_iterations", "max_steps", "newton_max_iterations"):
            if int(getattr(self, name)) < 1:
                raise InputError(f"continuation setting {name} must be a positive integer")

    @property
    def newton(self) -> dict:
        return {"max_iterations": self.newton_max_iterations, "step_tolerance": self.newton_step_tolerance,
                "residual_tolerance": self.newton_residual_tolerance}


@dataclass
class Point:
    """An accepted point: all parameters, scalars and functionals there, and how it was found
    (newton_reason: "converged" or "stalled: ...", see `newton.correct`; newton_residual: the
    scaled residual at the corrector's last iterate; krylov_iterations: the Krylov iterations an
    iterative linear solver spent since the previous point, its rejected steps, tangent and
    event location included, 0 with the direct one)."""

    index: int
    parameters: dict
    scalars: dict
    functionals: dict
    newton_iterations: int
    step: float
    tangent_parameter: float
    seconds: float
    observables: dict = field(default_factory=dict)
    stability: dict | None = None
    newton_reason: str = "converged"
    newton_residual: float = float("nan")
    krylov_iterations: int = 0


@dataclass
class Branch:
    parameter: str
    points: list[Point] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)
    branch_points: list = field(default_factory=list)
    stop_reason: str = ""
    last: State | None = None  # state and tangent at the last point
    last_tangent: State | None = None
    counts: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)
    # sign changes whose location failed: {kind, after_point, between: [p_a, p_b], reason}
    unlocated: list[dict] = field(default_factory=list)
    krylov_seen: int = field(default=0, repr=False)  # the linear solver's Krylov iterations at the last point

    def values(self, name: str) -> np.ndarray:
        """A parameter, scalar or functional along the branch."""
        for group in ("parameters", "scalars", "functionals", "observables"):
            if name in getattr(self.points[0], group):
                return np.array([getattr(point, group)[name] for point in self.points])
        raise KeyError(name)

    def events_of(self, kind: str) -> list[Event]:
        return [event for event in self.events if event.kind == kind]


class JsonLines:
    """Append-only JSON lines on MPI rank 0: each record is flushed and synced as it is written."""

    def __init__(self, path: Path | str | None):
        self.path = None if path is None else Path(path)
        self._file = None
        if self.path is not None and io.is_root():
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "w")

    def write(self, record: dict) -> None:
        if self._file is not None:
            self._file.write(io.dumps(record) + "\n")
            self._file.flush()
            os.fsync(self._file.fileno())

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def point_record(system: LinearSystem, state: State) -> dict:
    """{parameters, scalars, functionals} at `state` (loaded into the problem)."""
    problem = system.problem
    system.load(state)
    return {
        "parameters": {name: problem.get_parameter(name) for name in problem.parameters},
        "scalars": dict(zip(problem.scalar_names, map(float, state.s))),
        "functionals": {name: functional_value(system, name) for name in problem.functionals},
        "observables": dict(problem.observables()) if problem.observables is not None else {},
    }


def _unit(system: LinearSystem, which: str, sign: float = 1.0) -> State:
    e = system.zero_state()
    if which == "p":
        e.p = sign
    return e


def continuation(problem: BifurcationProblem, parameter: str, bounds: tuple[float, float],
                 settings: ContinuationSettings = ContinuationSettings(), events: Sequence[TestFunction] = (),
                 stream: Path | str | None = None, keep_event_states: bool = False, stability=None,
                 start: State | None = None, start_tangent: State | None = None, on_point=None,
                 checkpoint=None) -> Branch:
    """Continue the solution in `problem` (its current u and scalars are the first guess) in `parameter`.

    The run starts at the parameter's current value, which must lie in bounds = (p_min, p_max),
    and stops when it leaves them (the last point is placed on the bound), after
    settings.max_steps points, or with ConvergenceError when the step falls below min_step.
    Returns the Branch; with `stream`, every point and event is also a line of that file.

    stability      a `StabilitySolver`: its eigenvalues are computed and streamed at every point,
                   and a change of the unstable count is located as a branch point
    start, start_tangent   start from this state (instead of the problem's), corrected on the
                   hyperplane through it orthogonal to start_tangent, and continue along that
                   tangent: how a branch is entered away from a fixed parameter value (switching)
    on_point       called as on_point(system, point, state) at every accepted point (field output);
                   where it returns False the branch stops there, with stop_reason "on_point"
    checkpoint     a `checkpoint.Checkpoint`: every accepted point is saved there; if it holds one
                   already, the run resumes from it (and the stream is rewritten from it first)
    """
    lo, hi = float(min(bounds)), float(max(bounds))
    p0 = problem.get_parameter(parameter) if start is None else start.p
    if not lo <= p0 <= hi:
        raise InputError(f"start value {parameter} = {p0:g} outside the continuation range [{lo:g}, {hi:g}]")
    system = LinearSystem(problem, parameter, settings.prefix, settings.field_weight, settings.linear_solver)
    return drive(system, Branch(parameter), (lo, hi), settings, list(events), JsonLines(stream), keep_event_states,
                 stability=stability, start=start, start_tangent=start_tangent, on_point=on_point, checkpoint=checkpoint)


def drive(system, branch: Branch, bounds, settings, tests, writer: JsonLines, keep_event_states: bool,
          **options) -> Branch:
    """Run the loop on `system` and always close the stream (its last line says why the run ended)
    and the system: the one driver of every kind of continuation (solutions, fold curves)."""
    started = time.perf_counter()
    try:
        run(system, branch, bounds, settings, tests, writer, keep_event_states, **options)
    except ConvergenceError as error:
        error.branch = branch  # the points computed before the stop stay usable
        raise
    finally:
        branch.counts = {**system.counts,
                         "accepted_at_stall": sum(point.newton_reason != "converged" for point in branch.points)}
        branch.seconds = {**system.seconds, "total": time.perf_counter() - started}
        stability = options.get("stability")
        if stability is not None:
            branch.counts.update({f"eigen_{key}": value for key, value in stability.counts.items()})
            branch.seconds.update({f"eigen_{key}": value for key, value in stability.seconds.items()})
        writer.write({"type": "end", "stop_reason": branch.stop_reason or "error", "points": len(branch.points),
                      "counts": branch.counts, "seconds": branch.seconds})
        writer.close()
        system.destroy()
    return branch


def run(system, branch, bounds, settings, tests, writer, keep_event_states, stability=None, start=None,
        start_tangent=None, on_point=None, checkpoint=None) -> None:
    """The continuation loop on any system with the `newton.LinearSystem` interface, from its loaded state
    (or, with a `checkpoint.Checkpoint` that exists, from the last point it saved)."""
    lo, hi = bounds
    name = system.parameter
    e_p = _unit(system, "p")
    if checkpoint is not None and checkpoint.exists():
        x, t, h, values, scale, spectrum = _resume(system, branch, writer, checkpoint, stability)
    else:
        x, t, h, values, scale, spectrum = _first_point(system, branch, writer, settings, tests, stability, start,
                                                         start_tangent, on_point, e_p)
        if checkpoint is not None:
            checkpoint.save(x, t, h, values, scale, branch)
    while len(branch.points) <= settings.max_steps and not branch.stop_reason:
        clock = time.perf_counter()
        guess = x.copy().axpy(h, t)
        result = _agreed(correct(system, guess, t, system.dot(t, guess), **settings.newton))
        guess.destroy()
        if result.converged:
            new_t = tangent(system, t)
            if system.dot(new_t, t) <= 0:  # turned back: a jump to another branch; retry smaller
                result = type(result)(result.state, result.iterations, False, "tangent reversed")
        if not result.converged:
            h *= settings.shrink
            log.info("step failed at %s = %.10g (%s); step -> %.3g", name, x.p, result.reason, h)
            if h < settings.min_step:
                branch.stop_reason = "minimum step"
                branch.last, branch.last_tangent = x, t
                raise ConvergenceError(
                    f"continuation in {name} stopped at {name} = {x.p:.12g} after {len(branch.points)} points: "
                    f"step below min_step = {settings.min_step:g} ({result.reason})")
            continue
        y, step = result.state, h
        leaving = not lo <= y.p <= hi
        if leaving:
            bound = hi if y.p > hi else lo
            weight = (bound - x.p) / (y.p - x.p)
            guess = x.copy().scale(1.0 - weight).axpy(weight, y)
            at_bound = _agreed(correct(system, guess, e_p, bound, **settings.newton))
            if at_bound.converged:
                y, result = at_bound.state, at_bound
                new_t = tangent(system, t)
                step = float(np.sign(h)) * system.norm(guess.axpy(-1.0, x))  # arclength to the bound, nearly
            else:  # the branch turns before the bound: keep the point outside, refactorised there
                system.load(y)
                system.residual()
                system.jacobian()
                new_t = tangent(system, t)
        new_spectrum = _stability(system, stability, y)
        if spectrum is not None and _crossings_to_separate(stability, spectrum, new_spectrum) and h > 1e3 * settings.min_step:
            # several eigenvalues crossed in one step: locate them one at a time (a multiple
            # eigenvalue, which crosses as one, is recognised by its cluster and kept)
            h *= settings.shrink
            log.info("%d eigenvalues crossed zero in one step at %s = %.10g; step -> %.3g",
                     abs(new_spectrum.n_unstable - spectrum.n_unstable), name, x.p, h)
            continue
        new_values = [test.evaluate(system, y, new_t) for test in tests]
        scale = [max(a, abs(b)) for a, b in zip(scale, new_values)]
        for test, before, after, largest in zip(tests, values, new_values, scale):
            if before * after < 0 and min(abs(before), abs(after)) > test.noise * largest:
                _event(system, branch, writer, test, x, t, step, before, after, settings, keep_event_states, y)
        if spectrum is not None and new_spectrum.n_unstable != spectrum.n_unstable:
            _branch_point(system, branch, writer, stability, x, t, y, spectrum, new_spectrum, settings,
                          keep_event_states)
        system.load(y)
        seconds = time.perf_counter() - clock
        _accept(system, branch, writer, y, new_t, result, step, seconds, new_spectrum, on_point)
        if hasattr(system, "accepted"):
            system.accepted()
        x, t, values, spectrum = y, new_t, new_values, new_spectrum
        newton_steps = result.iterations + result.estimated  # as if the confirming step were solved
        if leaving:
            branch.stop_reason = branch.stop_reason or "parameter bound"
        elif newton_steps <= settings.easy_iterations:
            h = min(h * settings.grow, settings.max_step)
        elif newton_steps >= settings.hard_iterations:
            h = max(h * settings.shrink, settings.min_step)
        if checkpoint is not None:
            checkpoint.save(x, t, h, values, scale, branch)
    if not branch.stop_reason:
        branch.stop_reason = "max_steps"
    branch.last, branch.last_tangent = x, t


def _resume(system, branch, writer, checkpoint, stability):
    """The loop's state at the checkpoint's last point; the branch and the stream as they were then."""
    from bifurcation.branch_points import BranchPoint

    x, t, h, values, scale, record = checkpoint.load(system)
    branch.points = [Point(**point) for point in record["points"]]
    branch.events = [Event(**event) for event in record["events"]]
    branch.branch_points = [BranchPoint.from_record(point) for point in record["branch_points"]]
    for point, kept in zip(branch.branch_points, record["branch_point_states"]):  # what switching there needs
        point.state, point.tangent, point.modes = kept
    branch.stop_reason = "" if record["stop_reason"] == "max_steps" else record["stop_reason"]  # may go on now
    for point in branch.points:  # the stream restarts with exactly what the checkpoint holds
        writer.write({"type": "point", "continued": system.parameter, **asdict(point)})
    for event in record["events"]:
        writer.write({"type": "event", **event})
    for point in record["branch_points"]:
        writer.write({"type": "branch_point", **point})
    system.load(x)
    system.residual()
    system.jacobian()  # factorised at x, as the loop expects after an accepted point
    log.info("resumed from %s at %s = %.12g (%d points)", checkpoint.folder, system.parameter, x.p, len(branch.points))
    return x, t, h, values, scale, _stability(system, stability, x)


def _first_point(system, branch, writer, settings, tests, stability, start, start_tangent, on_point, e_p):
    name = system.parameter
    clock = time.perf_counter()
    if start is None:
        first = _agreed(correct(system, system.state(), e_p, system.problem.get_parameter(name), **settings.newton))
        orientation = _unit(system, "p", settings.direction)
    else:
        first = _agreed(correct(system, start, start_tangent, system.dot(start_tangent, start), **settings.newton))
        orientation = start_tangent
    if not first.converged:
        raise ConvergenceError(f"first point at {name} = {first.state.p:.12g}: {first.reason}")
    x, t = first.state, tangent(system, orientation)
    values = [test.evaluate(system, x, t) for test in tests]
    scale = [abs(value) for value in values]  # largest |test value| so far
    spectrum = _stability(system, stability, x)
    _accept(system, branch, writer, x, t, first, 0.0, time.perf_counter() - clock, spectrum, on_point)
    return x, t, settings.step, values, scale, spectrum
def _crossings_to_separate(solver, before, after) -> bool:
    """More than one eigenvalue crossed zero, and they are not one multiple eigenvalue."""
    jump = abs(after.n_unstable - before.n_unstable)
    if jump < 2:
        return False
    values = np.sort(np.abs(after.eigenvalues.real))[:jump]
    return float(values[-1] - values[0]) > solver.settings.cluster * float(np.median(np.abs(after.eigenvalues)))


def _agreed(result: NewtonResult) -> NewtonResult:
    """The corrector's verdict, the same on every rank of the run: a failure on one rank (a NaN
    that only it sees, in a problem each rank solves alone) is a failure on all, so that every
    rank takes the same branch of the loop and none waits for the others forever."""
    comm = io.world()
    if comm is None or comm.size == 1:
        return result
    from mpi4py import MPI

    if comm.allreduce(bool(result.converged), op=MPI.LAND) == result.converged:
        return result
    return NewtonResult(result.state, result.iterations, False, "the corrector failed on another MPI rank")


def _stability(system, solver, state):
    if solver is None:
        return None
    system.load(state)
    return solver.compute()


def _unlocated(branch, writer, kind: str, x, y, error: ConvergenceError) -> None:
    """A sign change bracketed by two accepted points whose location failed: the branch goes on
    (both points are good), and the bracket is reported instead of a located value."""
    record = {"kind": kind, "after_point": len(branch.points) - 1, "between": [x.p, y.p], "reason": str(error)}
    branch.unlocated.append(record)
    writer.write({"type": "unlocated", **record})
    log.warning("%s between %s = %.10g and %.10g not located (%s); continuing", kind, branch.parameter, x.p, y.p, error)


def _branch_point(system, branch, writer, solver, x, t, y, before, after, settings, keep):
    from bifurcation.branch_points import locate_branch_point

    try:
        point = locate_branch_point(system, solver, x, t, y, before, after, len(branch.points) - 1,
                                    settings.event_tolerance, settings.newton, keep)
    except ConvergenceError as error:
        _unlocated(branch, writer, "branch_point", x, y, error)
        return
    branch.branch_points.append(point)
    writer.write({"type": "branch_point", **point.as_record()})


def _krylov_iterations(system) -> int:
    return getattr(system, "counts", {}).get("krylov_iterations", 0)


def _accept(system, branch, writer, x, t, result: NewtonResult, step, seconds, spectrum=None, on_point=None):
    record = point_record(system, x)
    iterations = result.iterations
    total = _krylov_iterations(system)
    point = Point(len(branch.points), record["parameters"], record["scalars"], record["functionals"], iterations, step,
                  t.p, seconds, record["observables"], None if spectrum is None else spectrum.as_record(),
                  result.reason, result.residual, total - branch.krylov_seen)
    branch.krylov_seen = total
    if result.stalled:
        log.info("point %d accepted at a stall: %s (scaled residual %.2g)", point.index, result.reason, result.residual)
    branch.points.append(point)
    writer.write({"type": "point", "continued": system.parameter, **asdict(point)})
    if on_point is not None and on_point(system, point, x) is False:
        branch.stop_reason = "on_point"
    log.debug("point %d: %s = %.12g (%d Newton iterations, step %.3g)", point.index, system.parameter, x.p, iterations, step)


def _event(system, branch, writer, test, x, t, step, before, after, settings, keep, y):
    try:
        state, tan, solves = locate(system, x, t, step, test, before, after, settings.event_tolerance,
                                    newton=settings.newton)
    except ConvergenceError as error:
        _unlocated(branch, writer, test.kind, x, y, error)
        return
    record = point_record(system, state)
    event = Event(test.kind, test.name, len(branch.points) - 1, system.parameter, state.p, record, solves,
                  state if keep else None, tan if keep else None)
    branch.events.append(event)
    writer.write({"type": "event", "kind": event.kind, "test": event.test, "after_point": event.index,
                  "continued": system.parameter, "value": event.value, **record})
    log.info("%s at %s = %.12g", event.kind, system.parameter, event.value)
