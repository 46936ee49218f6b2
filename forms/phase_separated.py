"""Phase-separated branches of the spatial model: a dense cluster beside a gas.

They bifurcate from the homogeneous branch at its branch points (the first one, mode
cos(pi x/L) in 1D, is where the cluster forms at one wall). `follow` switches there
(`bifurcation.switching`: both signs, i.e. the cluster at either wall) and continues each new
branch in f with the stability count at every point, the folds located; `rows` gives per point
the keys of the command-line interface: f, p, eps_min, f_gas, n_unstable.

The gas plateau f_gas is 1/zeta where zeta is largest, 1/(1 + eps_max): on the phase-separated
branch the gas is the dilute end of the profile, and for domains much wider than a front it is
the gas-side binodal of the area rule, while p tends to P* (`forms.area_rule.binodal`).

Stability window. The unstable eigenvalue of the subcritical part of the branch (between the
branch point and the fold) grows to about 0.8 at Gamma = 0.9 and L = 100 (thermal mass), farther
from zero than the 6 eigenvalues nearest zero (|lambda| <= 0.7 measured); a window of 6 then
loses it and counts 0 there (a false pair of branch points), so the eigen-analysis here asks for
12, and `ConfirmedStability` widens the window wherever a count changes and a wider one
disagrees (L = 200: the eigenvalue reaches 1.2, 12 nearest zero reach 0.7). Spurious eigenvalues
of order one at isolated points came from inexact shift-and-invert solves across wide clusters
(now refined, `bifurcation.eigen`); `stability_changes` still flags a count that differs from
both neighbours at a single point (`isolated_point`).

States on the branch. `follow(..., keep_states=True)` keeps the state at every accepted point
(1D fields are small), so that `state_at` can return the corrected state at a given f on the
stable part of a branch, and `transfer` can carry it to another mesh (1D: nodal values
interpolated on the dof coordinates) as the start of a Newton solve at fixed f there.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace

import numpy as np

from bifurcation.continuation import ContinuationSettings, continuation
from bifurcation.eigen import StabilitySettings, StabilitySolver
from bifurcation.errors import ConvergenceError, InputError
from bifurcation.events import Fold
from bifurcation.newton import LinearSystem, State, correct
from bifurcation.switching import ConfirmedStability, SwitchedBranch, SwitchSettings, switch
from forms.area_rule import binodal
from forms.homogeneous import spinodal
from forms.spatial import Domain, SpatialModel, finite_size_spinodal, marginal_k2, spatial_model

__all__ = ["STABILITY", "CONTINUATION", "SWITCH", "PhaseSeparatedBranch", "first_branch_point", "follow", "rows",
           "state_at", "transfer", "solve_at", "plateau", "coexistence", "cluster_state", "gas_decay_length",
           "gathered_profile"]

log = logging.getLogger(__name__)

STABILITY = StabilitySettings(nev=12)
# The arclength's field part is the dof-averaged u = ln(zeta - 1), which falls by tens inside a
# growing cluster: steps up to 1 in that norm move f by ~0.01 on the stable branch.
CONTINUATION = ContinuationSettings(step=0.02, max_step=1.0, max_steps=600)
# The corrector's basin shrinks as the domain grows (the branch's curvature in f grows like L^2):
# 0.025 is entered at L = 100; at L = 200 the retries halve it twice (logged)
SWITCH = SwitchSettings(amplitude=0.025)


@dataclass
class PhaseSeparatedBranch:
    """One switched branch of the spatial model, with what the interface reports about it."""

    switched: SwitchedBranch
    rows: list[dict]
    folds: list[dict]  # {f, p} at each located fold
    stability_changes: list[dict]  # {f, p, n_unstable_before, n_unstable_after, at_fold, isolated_point, kind}
    contrast: float  # the smallest eps_max/eps_min along the branch (1 on a homogeneous state)
    states: list[State] = field(default_factory=list, repr=False)

    @property
    def branch(self):
        return self.switched.branch

    def as_record(self) -> dict:
        s = self.switched
        return {"direction": s.mode, "sign": s.sign, "amplitude": s.amplitude, "departure": s.departure,
                "curvature": s.curvature, "leaves": {1: "forwards", -1: "backwards"}.get(s.leaves),
                "attempts": [vars(a) for a in s.attempts], "stop_reason": self.branch.stop_reason,
                "points": self.rows, "folds": self.folds, "stability_changes": self.stability_changes,
                "contrast": self.contrast, "error": s.error,
                "unlocated": self.branch.unlocated}

    def destroy(self) -> None:
        for state in self.states:
            state.destroy()
        self.states = []


def plateau(point) -> float:
    """f_gas at an accepted point: 1/(1 + eps_max)."""
    return 1.0 / (1.0 + point.observables["eps_max"])


def rows(branch) -> list[dict]:
    """Per point: f, p, eps_min, f_gas, n_unstable, marginal and floor (None without stability;
    marginal: some eigenvalue within the eigen-solve's resolution floor, so that n_unstable == 0 is
    not stable), and how Newton accepted the point (newton_reason, newton_residual)."""
    return [{"f": point.parameters["f"], "p": point.functionals["p"], "eps_min": point.observables["eps_min"],
             "f_gas": plateau(point), "n_unstable": None if point.stability is None else point.stability["n_unstable"],
             "marginal": None if point.stability is None else point.stability.get("marginal"),
             "floor": None if point.stability is None else point.stability.get("floor"),
             "newton_reason": point.newton_reason, "newton_residual": point.newton_residual}
            for point in branch.points]


def first_branch_point(model: SpatialModel, bounds: tuple[float, float], stability: StabilitySolver,
                       settings: ContinuationSettings = ContinuationSettings(step=0.01, max_step=0.01),
                       on_point=None):
    """The homogeneous branch continued in f over `bounds` from the loaded state (which should be
    homogeneous at bounds[0]) up to its first branch point; returns (branch, point), the point's
    state and tangent kept for switching. on_point as for `bifurcation.continuation.continuation`."""
    branch = continuation(model.problem, "f", bounds, settings, stability=stability, keep_event_states=True,
                          on_point=on_point)
    if not branch.branch_points:
        raise ConvergenceError(f"no branch point on the homogeneous branch for f in {bounds}")
    return branch, branch.branch_points[0]


def follow(model: SpatialModel, point, bounds: tuple[float, float] = (0.5, 0.97),
           settings: ContinuationSettings = CONTINUATION, switch_settings: SwitchSettings = SWITCH,
           stability: StabilitySolver | bool = True, keep_states: bool = False, stream=None,
           directions=None, checkpoints=None, stability_settings: StabilitySettings = STABILITY,
           on_point=None) -> list[PhaseSeparatedBranch]:
    """Switch at `point` and continue every new branch in f within `bounds`, with its folds, and with
    stability: a given solver, True for a `ConfirmedStability` made here (with `stability_settings`),
    False for none.
    `directions`: which kernel directions (`bifurcation.switching.kernel_directions`; default all).
    `checkpoints(direction, sign)`: each branch's checkpoint, as for `bifurcation.switching.switch`.
    `on_point(system, point, state)`: called at every accepted point of every branch, as for
    `bifurcation.continuation.continuation` (returning False stops that branch there).

    A branch that cannot be entered, or whose continuation stops, keeps its error (and the points
    before it) and the others are still followed. Raises ConvergenceError if a switched branch is
    not inhomogeneous at every point (it would have fallen back onto the homogeneous branch):
    eps_max/eps_min must exceed 1 + 1e-3 h.
    """
    switched = []
    count = 4 if len(point.modes) == 2 else len(point.modes)  # a double kernel: both modes, their sum, difference
    # one branch at a time, so that each keeps its own states and, with stability=True, its own
    # eigen-solver (warm starts and counts do not carry over from the other branch)
    for index in range(count) if directions is None else directions:
        for sign in switch_settings.signs:
            own = stability is True
            solver = ConfirmedStability(model.problem, stability_settings) if own else (stability or None)
            kept: list[State] = []

            def accepted(system, p, x, kept=kept):
                if keep_states:
                    kept.append(x.copy())
                return None if on_point is None else on_point(system, p, x)
            one = replace(switch_settings, signs=(sign,))
            try:
                (branch,) = switch(model.problem, point, bounds, settings, one, stability=solver, events=[Fold()],
                                   stream=stream, on_point=accepted, directions=(index,), record_failures=True,
                                   checkpoints=checkpoints)
            finally:
                if own:
                    solver.destroy()
            switched.append(_describe(branch, kept))
    return switched


def _describe(switched: SwitchedBranch, states: list[State]) -> PhaseSeparatedBranch:
    branch = switched.branch
    if not branch.points:
        return PhaseSeparatedBranch(switched, [], [], [], math.nan, states)
    table = rows(branch)
    folds = [_located(branch, e) for e in branch.events_of("fold")]
    counts = [row["n_unstable"] for row in table]
    # a count that differs from both neighbours at a single point, through an eigenvalue far from
    # zero: the eigen-solve's spurious eigenvalue (see ConfirmedStability), reported but flagged
    isolated = {i for i in range(1, len(counts) - 1)
                if counts[i] != counts[i - 1] and counts[i] != counts[i + 1] and counts[i - 1] == counts[i + 1]}
    changes = []
    for bp in branch.branch_points:
        # the count changes at a fold too (an eigenvalue crosses zero there): recognised by its place
        at_fold = any(abs(bp.value - fold[branch.parameter]) <= 1e-8 for fold in folds)
        suspect = bp.index in isolated or bp.index + 1 in isolated
        changes.append({**_located(branch, bp), "n_unstable_before": bp.count_before,
                        "n_unstable_after": bp.count_after, "at_fold": at_fold, "isolated_point": suspect,
                        "kind": "fold" if at_fold else bp.kind})
    contrast = min(point.observables["eps_max"] / point.observables["eps_min"] for point in branch.points)
    if not contrast > 1.0 + 1e-3 * switched.amplitude:
        raise ConvergenceError(f"switched branch (sign {switched.sign:+d}) is homogeneous somewhere: "
                               f"min eps_max/eps_min = {contrast:.6g}")
    name = branch.parameter
    for fold in folds:
        log.info("fold at %s = %.10g, p = %.10g", name, fold[name], fold["p"])
    for change in changes:
        log.info("unstable count %d -> %d at %s = %.10g (%s)", change["n_unstable_before"], change["n_unstable_after"],
                 name, change[name], change["kind"])
    return PhaseSeparatedBranch(switched, table, folds, changes, contrast, states)


def _located(branch, event) -> dict:
    """f and p of an event (a fold, a branch point) on a branch; continued in another parameter, its
    value too, under that parameter's name."""
    found = {"f": event.value if branch.parameter == "f" else event.record["parameters"]["f"],
             "p": event.record["functionals"]["p"]}
    if branch.parameter != "f":
        found[branch.parameter] = event.value
    return found


def state_at(model: SpatialModel, branch: PhaseSeparatedBranch, f: float) -> State:
    """The corrected state at filling f where `branch` last crosses f after its last fold (the
    stable cluster-plus-gas stretch of a subcritical branch); needs keep_states=True."""
    if not branch.states:
        raise InputError("state_at needs a branch followed with keep_states=True")
    table = branch.rows
    after = max((event.index for event in branch.branch.events_of("fold")), default=-1)
    candidates = [i for i in range(after + 1, len(table) - 1) if (table[i]["f"] - f) * (table[i + 1]["f"] - f) <= 0]
    if not candidates:
        raise InputError(f"the branch does not cross f = {f} after its last fold")
    i = candidates[-1]
    weight = (f - table[i]["f"]) / (table[i + 1]["f"] - table[i]["f"])
    guess = branch.states[i].copy().scale(1.0 - weight).axpy(weight, branch.states[i + 1])
    return solve_at(model, guess, f)


def solve_at(model: SpatialModel, guess: State, f: float, newton: dict | None = None) -> State:
    """Newton at fixed f from `guess` (its p is replaced by f); the result is loaded into the model."""
    system = LinearSystem(model.problem, "f")
    try:
        e_f = system.zero_state()
        e_f.p = 1.0
        start = State(guess.u.copy(), guess.s.copy(), f)
        result = correct(system, start, e_f, f, **(newton or {"max_iterations": 30, "step_tolerance": 1e-12}))
        start.destroy()
        e_f.destroy()
        if not result.converged:
            raise ConvergenceError(f"Newton at f = {f}: {result.reason}")
        system.load(result.state)
        return result.state
    finally:
        system.destroy()


def gathered_profile(model: SpatialModel, u) -> tuple[np.ndarray, np.ndarray]:
    """(x, u) at every dof of the (1D) mesh, sorted by x, on every rank."""
    V = model.problem.u.function_space
    n = V.dofmap.index_map.size_local
    x = V.tabulate_dof_coordinates()[:n, 0]
    values = u.getArray(readonly=True)[:n]
    comm = model.mesh.comm
    xs = np.concatenate(comm.allgather(x))
    us = np.concatenate(comm.allgather(np.array(values)))
    order = np.argsort(xs, kind="stable")
    return xs[order], us[order]


def transfer(source: SpatialModel, state: State, target: SpatialModel) -> State:
    """The state of `source` on the mesh of `target` (1D, the same interval): u interpolated linearly
    between the source's dof coordinates (u = ln(zeta - 1) is smooth through the fronts), scalars
    and parameter copied."""
    if source.domain.dim != 1 or target.domain.dim != 1 or source.domain.length != target.domain.length:
        raise InputError("transfer is for states on the same 1D interval")
    xs, us = gathered_profile(source, state.u)
    V = target.problem.u.function_space
    n = V.dofmap.index_map.size_local
    x = V.tabulate_dof_coordinates()[:n, 0]
    u = target.problem.x.duplicate()
    u.getArray()[:n] = np.interp(x, xs, us)
    from petsc4py import PETSc

    u.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
    return State(u, state.s.copy(), state.p)


def coexistence(model: SpatialModel) -> dict:
    """p and the gas plateau f_gas at the loaded state (global)."""
    observables = model.problem.observables()
    return {"p": math.exp(float(model.problem.get_scalars()[0])), "f_gas": 1.0 / (1.0 + observables["eps_max"]),
            "eps_min": observables["eps_min"]}


def cluster_state(params, length: float, f: float, gamma: float, cells_per_diameter: int = 4,
                  upper: float | None = None) -> tuple[SpatialModel, PhaseSeparatedBranch, State]:
    """The stable one-cluster state at filling f on the interval [0, length] (P1, `cells_per_diameter`):
    returns (model, branch, state), the state corrected at f and loaded into the model.

    The homogeneous branch is continued from 0.005 below the bulk spinodal to its first branch
    point, the cos(pi x/L) mode (checked: the count goes from 0 to 1 there), and the branch
    switched there (the one whose cluster sits at the wall x = length) is followed through its fold to f, up to `upper`
    (default 0.01 beyond f or the branch point, whichever is larger), with up to 2 L points (the
    branch takes ~L points from its branch point to f = 0.8 at Gamma = 0.9).

    Why from below the bulk spinodal: beyond it the homogeneous state is already unstable to the
    longest modes, and the first change of the count that a continuation started there finds is
    a shorter mode's. With R = 0 at Gamma = 0.9 the bulk spinodal is f = 0.7847; from f = 0.79 on
    L = 200 the first change is cos(5 pi x/L) (4 -> 5 unstable), whose branch carries two and a
    half clusters, each in a cell of 40 diameters: its P and f_gas are those of the one-cluster
    state at L = 40, whose gas plateau is 8e-4 off the area rule.
    Why the homogeneous continuation stops halfway to the cos(2 pi x/L) branch point (the
    dispersion relation's): beyond it there is nothing to find here, and among the closely spaced
    branch points of long boxes MUMPS's workspace estimate falls short (INFOG(1) = -9 from
    f = 0.7905 on at L = 400, and at L = 800 already between the first and second branch points;
    the corrector then factorises again with more, `newton.BorderedSolver`), a cost for nothing.
    """
    start = float(spinodal(params, gamma).f[0]) - 0.005
    first, second = (finite_size_spinodal(params, n * math.pi / length, gamma) for n in (1, 2))
    model = spatial_model(params, Domain(1, "interval", length, None, round(cells_per_diameter * length), 1),
                          start, gamma)
    stability = StabilitySolver(model.problem, STABILITY)
    try:
        _, point = first_branch_point(model, (start, 0.5 * (first + second)), stability)
    finally:
        stability.destroy()
    if (point.count_before, point.count_after) != (0, 1):
        raise ConvergenceError(f"the first branch point at f = {point.value:.10g} is not the first mode's: the unstable "
                               f"count goes from {point.count_before} to {point.count_after}")
    settings = replace(CONTINUATION, max_steps=max(CONTINUATION.max_steps, round(2 * length)))
    # the corrector's basin at the branch point shrinks like L^-2 (see SWITCH): at L = 800,
    # Gamma = 0.8 it is entered only below h = 4e-4, the smallest amplitude of SWITCH's retries
    switch_settings = replace(SWITCH, signs=(1,), retries=SWITCH.retries + 2)
    upper = max(f, point.value) + 0.01 if upper is None else upper
    (branch,) = follow(model, point, (0.5 * start, upper), settings, switch_settings=switch_settings, stability=False,
                       keep_states=True)
    try:
        return model, branch, state_at(model, branch, f)
    except InputError:
        # a branch that stopped before f (kept by `follow` with its error): that error is the reason
        if branch.switched.error is None:
            raise
        raise ConvergenceError(branch.switched.error) from None


def gas_decay_length(params, gamma: float) -> float:
    """sqrt(F/Phi_zeta) at the area rule's gas (P*, f_gas*): how far from a front the gas profile
    takes to relax (zeta - zeta_g ~ exp(-x/ell), linearised (F zeta')' = Phi about the plateau).

    Why: on a finite interval the gas stretch between the front and the wall is about
    D = L (1 - f)/(1 - f_gas*) long, and the plateau at the wall misses f_gas* by ~exp(-D/ell):
    the finite-size error of f_gas falls exponentially in L at the rate (1 - f)/((1 - f_gas*) ell).
    The gas is the homogeneous state at f_gas* (its pressure is P*), where the dispersion relation's
    marginal k^2 = -Phi_zeta/F is -1/ell^2.
    """
    f_gas = float(binodal(params, gamma).f_gas[0])
    return 1.0 / math.sqrt(-float(marginal_k2(params, np.array([f_gas]), gamma)[0]))
