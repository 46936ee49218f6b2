"""Branch switching: from a located branch point onto the branches that bifurcate there.

At a branch point x_bp (a `BranchPoint` located with keep_event_states=True: its state, the
old branch's tangent t and the critical mode(s)), each bifurcating branch is entered along a
direction v of the kernel:

* v is the critical mode as a State (field, scalars, no parameter component), made orthogonal
  to t and of unit length in the weighted inner product of continuation;
* the predictor is x_bp + h v, with h a chosen small distance (`SwitchSettings.amplitude`, in
  that norm), not a normal-form amplitude: the normal form's cubic coefficient would need third
  derivatives and a second-order solve, and a wrong h is caught by the check below anyway;
* the corrector works on the hyperplane <v, x - x_bp> = h, orthogonal to v through the
  predictor (`continuation(..., start=predictor, start_tangent=v)`). The old branch runs along
  t, orthogonal to v, so it meets that hyperplane only far from x_bp (not at all where a
  symmetry keeps its v-component zero): the corrector cannot fall back onto it near x_bp;
* the corrected point is checked to be off the old branch: its field's component along the
  field of v, relative to h, is the `departure`, 1 when the displacement is all in the mode and
  near 0 when the hyperplane is met by sliding along the old branch in the parameter. Below
  `min_departure` h is grown, and after a corrector failure or a point beyond the parameter
  bounds shrunk, and the switch retried (up to 1 + 2 `retries` attempts); every attempt is
  logged and kept;
* the new branch is continued from that point with its tangent oriented by v, i.e. away from
  the branch point: it then moves in the parameter whichever way the branch goes (backwards at a
  subcritical pitchfork), and (p_1 - p_bp)/h^2 estimates the normal form's curvature.

Both signs of v give the two halves of a pitchfork (or the two sides of a transcritical
branch); v is first made positive at its field's largest value, so that sign +1 names the same
half whatever the eigen-solver's sign, which changes with the partition. At a multiple zero
eigenvalue (a disk's first mode, a square) the kernel is not reduced: each computed kernel mode
is a direction, after orthonormalisation, and for a double zero also their normalised sum and
difference. The corrector then lands on the branch nearest
each direction. For a square's first (cos(pi x/L), cos(pi y/L)) pair these four directions are
its axes and its diagonals, whichever orthonormal pair the eigensolver returned (and so both
the stripes and the mixed branches are found when the pair is one of the two); for O(2) (a
disk's m = 1) every direction gives the same branch, rotated. Branches along other
combinations, or at a kernel of dimension three and more beyond its computed modes, are not
sought; duplicates are not removed (`directions` picks some where a symmetry makes them
equivalent). A continuous symmetry (the disk's rotations) makes every non-symmetric branch a
circle of copies with a zero eigenvalue along it: follow those in a fixed-point subspace (the
half-disk), where the kernel is simple.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace

import numpy as np

from bifurcation.continuation import Branch, ContinuationSettings, continuation
from bifurcation.eigen import StabilitySettings, StabilitySolver
from bifurcation.errors import ConvergenceError, InputError
from bifurcation.newton import LinearSystem, State, correct

__all__ = ["SwitchSettings", "Attempt", "SwitchedBranch", "kernel_directions", "departure", "enter", "switch",
           "ConfirmedStability"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SwitchSettings:
    """How a branch is entered.

    amplitude       h: the predictor's distance from the branch point along the unit direction
                    (continuation's weighted norm)
    min_departure   the corrected point must have moved at least this fraction of h along the mode
    retries         up to 1 + 2 retries attempts
    grow            h is multiplied (too close to the old branch) or divided (corrector failed) by this
    signs           which halves: +1, -1 or both
    """

    amplitude: float = 0.05
    min_departure: float = 0.5
    retries: int = 3
    grow: float = 2.0
    signs: tuple = (1, -1)

    def __post_init__(self):
        if not (math.isfinite(self.amplitude) and self.amplitude > 0):
            raise InputError(f"switch amplitude = {self.amplitude!r} must be a positive number")
        if not 0 < self.min_departure < 1:
            raise InputError(f"switch min_departure = {self.min_departure!r} must lie in (0, 1)")
        if self.grow <= 1 or self.retries < 0:
            raise InputError("switch grow must exceed 1 and retries be >= 0")
        if not self.signs or any(sign not in (1, -1) for sign in self.signs):
            raise InputError(f"switch signs = {self.signs!r} must be a non-empty tuple of +1/-1")


@dataclass
class Attempt:
    amplitude: float
    departure: float
    outcome: str  # "accepted", "too close to the old branch", "beyond the parameter bounds", or the corrector's failure


@dataclass
class SwitchedBranch:
    """One switched branch: how it was entered and the continued branch."""

    mode: int  # which kernel direction
    sign: int
    amplitude: float  # the h that was accepted
    departure: float
    curvature: float  # (p_1 - p_bp)/h^2: the normal form's p'' / 2 along the new branch, estimated
    leaves: int  # +1 / -1: the sign of dp/ds at the first point (-1: backwards, a subcritical pitchfork)
    attempts: list[Attempt]
    branch: Branch  # with record_failures, what was computed before the failure (maybe no point)
    start: State = field(repr=False, default=None)  # the corrected first point
    error: str | None = None  # why the branch could not be entered or followed further


def _require(point) -> None:
    if point.state is None or point.tangent is None:
        raise InputError("switching needs the branch point's state and tangent: continue with keep_event_states=True")
    if not point.modes:
        raise InputError("switching needs the branch point's critical modes")


def kernel_directions(system: LinearSystem, point) -> list[State]:
    """The critical modes as States (p = 0), orthonormalised against the old tangent and each other
    in the weighted inner product (Gram-Schmidt, the tangent first)."""
    _require(point)
    t = point.tangent.copy().scale(1.0 / system.norm(point.tangent))
    basis, directions = [t], []
    for mode in point.modes:
        v = State(mode.u.copy(), np.array(mode.s, dtype=float), 0.0)
        for b in basis:
            v.axpy(-system.dot(v, b), b)
        size = system.norm(v)
        if size == 0:
            raise ConvergenceError("a critical mode is parallel to the old branch's tangent: not a branch point")
        v.scale(1.0 / size)
        basis.append(v)
        directions.append(v)
    t.destroy()
    if len(directions) == 2:
        # The two computed modes are an arbitrary orthonormal pair of the kernel (which pair depends
        # on the partition and the SLEPc release). Rotated to extremise the quartic moment sum v^4,
        # they become the pair a symmetry of the kernel singles out (a square's axes or diagonals,
        # whatever the solver returned); with their sum and difference, the other pair.
        a, b = (_oriented(system, v) for v in _canonical_pair(system, *directions))
        return [a, b, a.copy().axpy(1.0, b).scale(math.sqrt(0.5)), a.copy().axpy(-1.0, b).scale(math.sqrt(0.5))]
    return [_oriented(system, v) for v in directions]


def _oriented(system: LinearSystem, v: State) -> State:
    """v, or -v, so that its field is positive at its largest |value| (ties within 1e-6, as at a
    symmetry's mirror dofs, go to the lexicographically smallest dof coordinates).

    The eigen-solver's sign is arbitrary and changes with the partition: without this the branch
    called sign +1 on one rank count was sign -1 on another (the two halves of a transcritical
    branch point are different states; the mirror halves of a pitchfork on an unstructured mesh
    differ by its asymmetry)."""
    V = system.problem.u.function_space
    n = V.dofmap.index_map.size_local * V.dofmap.index_map_bs
    values = v.u.getArray(readonly=True)[:n]
    comm = system.problem.comm
    from mpi4py import MPI

    top = comm.allreduce(float(np.abs(values).max()) if n else 0.0, op=MPI.MAX)
    near = np.flatnonzero(np.abs(values) >= (1.0 - 1e-6) * top)
    x = V.tabulate_dof_coordinates()[:n]
    local = min(((tuple(np.round(x[i // V.dofmap.index_map_bs], 8)), float(np.sign(values[i]))) for i in near),
                default=None)
    chosen = min(item for item in comm.allgather(local) if item is not None)
    return v.scale(-1.0) if chosen[1] < 0 else v


def _canonical_pair(system, a: State, b: State) -> tuple[State, State]:
    """(a, b) rotated by the angle that maximises sum_i v_i^4 over v = cos(t) a + sin(t) b (dofs,
    summed over ranks): a definite choice within a two-dimensional kernel, up to its symmetries."""
    x, y = a.u.getArray(readonly=True), b.u.getArray(readonly=True)
    comm = system.problem.comm
    moments = [comm.allreduce(float(np.sum(x ** (4 - k) * y ** k))) for k in range(5)]
    binomial = [1, 4, 6, 4, 1]
    angles = np.linspace(0.0, math.pi, 1440, endpoint=False)  # v and -v have the same moment
    quartic = sum(c * m * np.cos(angles) ** (4 - k) * np.sin(angles) ** k
                  for k, (c, m) in enumerate(zip(binomial, moments)))
    t = float(angles[int(np.argmax(np.round(quartic, 12)))])
    first = a.copy().scale(math.cos(t)).axpy(math.sin(t), b)
    second = a.copy().scale(-math.sin(t)).axpy(math.cos(t), b)
    return first, second


def departure(system: LinearSystem, x: State, origin: State, v: State, h: float) -> float:
    """The field of x - origin along the field of v, relative to h: 1 for a displacement along v."""
    shift = x.u.copy()
    shift.axpy(-1.0, origin.u)
    along = shift.dot(v.u) / v.u.dot(v.u)
    shift.destroy()
    return float(along / h)


def enter(system: LinearSystem, point, v: State, h: float, newton: dict) -> tuple[State | None, Attempt]:
    """One attempt: predictor x_bp + h v, corrected on <v, x> = <v, predictor>."""
    predictor = point.state.copy().axpy(h, v)
    result = correct(system, predictor, v, system.dot(v, predictor), **newton)
    predictor.destroy()
    if not result.converged:
        result.state.destroy()
        return None, Attempt(h, math.nan, f"corrector failed: {result.reason}")
    return result.state, Attempt(h, departure(system, result.state, point.state, v, h), "accepted")


def switch(problem, point, bounds: tuple[float, float], settings: ContinuationSettings = ContinuationSettings(),
           switch_settings: SwitchSettings = SwitchSettings(), *, stability=None, events=(), stream=None,
           keep_event_states: bool = False, on_point=None, directions=None,
           record_failures: bool = False, checkpoints=None) -> list[SwitchedBranch]:
    """Every branch bifurcating at `point` along its kernel directions (both signs), each continued
    in the branch point's parameter within `bounds` with `settings` (stability, events, on_point
    as for `continuation`). `stream`, if given, is a format string with fields {mode} and {sign}
    naming each branch's JSON-lines file. `directions`: the indices of the kernel directions to
    follow (default all; where a symmetry makes some of them equivalent, one stands for all).
    `checkpoints(direction, sign)`, if given, returns each branch's `checkpoint.Checkpoint` (or
    None): a branch whose checkpoint exists resumes from its last point there.

    Raises ConvergenceError if some direction cannot be entered with any amplitude, or its
    continuation stops; with record_failures the failure is kept in that branch's `error` (with
    the points computed before it) and the other branches are still followed.
    """
    _require(point)
    parameter = point.parameter
    system = LinearSystem(problem, parameter, settings.prefix, settings.field_weight)
    switched = []
    try:
        for index, direction in enumerate(kernel_directions(system, point)):
            if directions is not None and index not in directions:
                direction.destroy()
                continue
            for sign in switch_settings.signs:
                v = direction.copy().scale(sign)
                start, attempts, h = None, [], switch_settings.amplitude
                for _ in range(1 + 2 * switch_settings.retries):
                    state, attempt = enter(system, point, v, h, settings.newton)
                    attempts.append(attempt)
                    if state is not None and not attempt.departure >= switch_settings.min_departure:
                        attempt.outcome = "too close to the old branch"
                    elif state is not None and not min(bounds) <= state.p <= max(bounds):
                        attempt.outcome = f"beyond the parameter bounds ({parameter} = {state.p:.6g})"
                    if attempt.outcome != "accepted":
                        if state is not None:
                            state.destroy()
                        state = None
                    log.info("switch at %s = %.10g, mode %d, sign %+d: h = %.3g, departure %.3f: %s", parameter,
                             point.value, index, sign, h, attempt.departure, attempt.outcome)
                    if state is not None:
                        start = state
                        break
                    # a corrector that fails is too far from the new branch (its basin shrinks with
                    # the distance from the branch point), as is a point beyond the bounds; one that
                    # lands near the old branch is too close
                    h = h * switch_settings.grow if attempt.outcome.startswith("too close") else h / switch_settings.grow
                error = None
                if start is None:
                    error = (f"could not switch at {parameter} = {point.value:.12g} along mode {index}, sign {sign:+d}: "
                             + "; ".join(f"h = {a.amplitude:.3g}: {a.outcome}" for a in attempts))
                    if not record_failures:
                        raise ConvergenceError(error)
                    log.warning("%s", error)
                    branch = Branch(parameter, stop_reason="not entered")
                else:
                    h = attempts[-1].amplitude
                    name = None if stream is None else str(stream).format(mode=index, sign="plus" if sign > 0 else "minus")
                    try:
                        checkpoint = None if checkpoints is None else checkpoints(index, sign)
                        branch = continuation(problem, parameter, bounds, settings, events, name, keep_event_states,
                                              stability=stability, start=start, start_tangent=v, on_point=on_point,
                                              checkpoint=checkpoint)
                    except ConvergenceError as failure:
                        if not record_failures:
                            raise
                        branch = getattr(failure, "branch", None) or Branch(parameter)
                        error = str(failure)
                        log.warning("switched branch (mode %d, sign %+d) stopped after %d points: %s", index, sign,
                                    len(branch.points), error)
                if not branch.points:  # a failure recorded before the first point
                    departure = math.nan if start is None else attempts[-1].departure
                    switched.append(SwitchedBranch(index, sign, h, departure, math.nan, 0, attempts, branch, start, error))
                    v.destroy()
                    continue
                first = branch.points[0]
                curvature = (first.parameters[parameter] - point.value) / h**2
                leaves = 1 if first.tangent_parameter > 0 else -1
                log.info("switched branch (mode %d, sign %+d) leaves %s in %s (curvature %.3g)", index, sign,
                         "forwards" if leaves > 0 else "backwards", parameter, curvature)
                switched.append(SwitchedBranch(index, sign, h, attempts[-1].departure, curvature, leaves, attempts,
                                               branch, start, error))
                v.destroy()
            direction.destroy()
    finally:
        system.destroy()
    return switched


class ConfirmedStability(StabilitySolver):
    """A `StabilitySolver` whose changes of the unstable count are confirmed by fresh solvers.

    Two ways a window count (the eigenvalues nearest zero) changes without an eigenvalue
    crossing zero, each seen on 1D wall-cluster branches:

    * the warm start: each eigen-solve starts from the previous one's eigenvectors, and on
      strongly non-normal problems (the scaled rows across a wide cluster) the computed
      eigenvalues then depend on that start beyond the solver's tolerance; a fresh solver (SLEPc's
      default start) does not return the spurious eigenvalue;
    * the window: an unstable eigenvalue that grows farther from zero than the nev nearest to it
      leaves the window (L = 200: the subcritical branch's one unstable eigenvalue reaches 1.2
      while the 12 nearest zero reach 0.7), a false pair of branch points.

    So whenever the count differs from the previous solve's, the state is solved again by a new
    StabilitySolver, and again with nev doubled until two successive windows give the same count;
    the narrower of those two is kept, and its nev used from then on. Disagreements are counted
    and logged. Counts exclude marginal eigenvalues (within the resolution floor, see
    `bifurcation.eigen`), so an eigenvalue that wanders around zero below the floor changes no
    count; one that enters or leaves the floor's band is confirmed like any other change, and
    `branch_points.locate_branch_point` declines to call it a crossing.
    """

    def __init__(self, problem, settings=None):
        self._base = settings or StabilitySettings()
        super().__init__(problem, self._base)
        self._last_count = None
        self.counts.update({"confirmations": 0, "rejected": 0, "widened": 0})

    def _fresh(self, nev: int, keep_modes: bool):
        fresh = StabilitySolver(self.problem, replace(self._base, nev=nev))
        try:
            return fresh.compute(keep_modes)
        finally:
            for key, value in fresh.seconds.items():  # the confirmation is eigen-solve time too
                self.seconds[key] = self.seconds.get(key, 0.0) + value
            fresh.destroy()

    def compute(self, keep_modes: bool = False):
        result = super().compute(keep_modes)
        if self._last_count is not None and result.n_unstable != self._last_count:
            self.counts["confirmations"] += 1
            nev = self.nev
            confirmed = self._fresh(nev, keep_modes)
            while confirmed.count == "window" and nev < self._base.max_nev:
                wider = self._fresh(min(2 * nev, self._base.max_nev), keep_modes)
                if wider.n_unstable == confirmed.n_unstable:  # the window at nev holds every unstable one
                    wider.destroy()
                    break
                nev = min(2 * nev, self._base.max_nev)
                confirmed.destroy()
                confirmed = wider
            if nev > self.nev:
                self.counts["widened"] += 1
                log.info("unstable count confirmed with nev = %d (was %d): kept from here on", nev, self.nev)
                self.nev = nev
            if confirmed.n_unstable != result.n_unstable:
                self.counts["rejected"] += 1
                log.info("unstable count %d (largest Re lambda %.4g) not confirmed by fresh eigen-solves: %d (%.4g)",
                         result.n_unstable, result.eigenvalues[0].real, confirmed.n_unstable,
                         confirmed.eigenvalues[0].real)
                result.destroy()
                result = confirmed
            else:
                confirmed.destroy()
        self._last_count = result.n_unstable
        return result
