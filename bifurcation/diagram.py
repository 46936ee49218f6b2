"""Automatic bifurcation diagrams: recursive branch switching, branches identified up to symmetry.

From a start branch continued with stability, every branch point found is switched at (each
kernel direction, both signs), each new branch is continued with stability in turn, and so on to
a given depth. Every branch point a `Fold()` event explains is recorded as that fold, not
switched at: its critical mode is the branch's own tangent.

A new branch is compared, point by point, with every branch known so far and with their images
under the problem's symmetries (maps State -> State given by the caller, e.g. `dof_symmetry`):
the distance of a point to a known branch is its weighted distance (continuation's inner
product) to that branch's polyline. When the first `match_points` points of a new branch all lie
within `match_tolerance` x (switch amplitude) of one known branch, the new branch is that
branch, or its mirror image, and is not followed further; the same test on its last
`match_points` points later on says it has run onto a known branch (a reconnection), and stops
it there. The two halves of a pitchfork entered at distance h from the branch point start at
order h apart, which the tolerance (a fraction of h) separates; a polyline's chord error is of
order (step)^2 times the curvature, well below it at the steps a branch is followed with.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from bifurcation import io
from bifurcation.continuation import ContinuationSettings, continuation
from bifurcation.eigen import StabilitySettings, StabilitySolver
from bifurcation.errors import ConvergenceError, InputError
from bifurcation.events import Fold
from bifurcation.newton import State
from bifurcation.switching import ConfirmedStability, SwitchSettings, switch

__all__ = ["DiagramSettings", "DiagramBranch", "Diagram", "bifurcation_diagram", "dof_symmetry", "plot_diagram"]

log = logging.getLogger(__name__)

Symmetry = Callable[[State], State]


@dataclass(frozen=True)
class DiagramSettings:
    """What an automatic diagram follows, and how.

    bounds            (p_min, p_max) of the continued parameter, for every branch
    depth             0: the start branch only; k: switch at branch points of branches of depth < k
    max_points        accepted points per branch at most
    budget            wall-time seconds; once spent, no new branch is started (the result says so)
    continuation      the settings of every continuation (its max_steps is replaced by max_points - 1)
    switch            how each branch is entered (its signs say which halves)
    stability         the eigen-solver's settings, one solver for the whole diagram
    confirm           use `switching.ConfirmedStability` (changes of the count confirmed by fresh solves)
    match_points      how many consecutive points must lie on a known branch for a match
    match_tolerance   a point lies on a branch within this fraction of switch.amplitude (weighted norm)
    """

    bounds: tuple[float, float]
    depth: int = 2
    max_points: int = 200
    budget: float = math.inf
    continuation: ContinuationSettings = ContinuationSettings()
    switch: SwitchSettings = SwitchSettings()
    stability: StabilitySettings = StabilitySettings()
    confirm: bool = False
    match_points: int = 3
    match_tolerance: float = 0.1

    def __post_init__(self):
        if len(self.bounds) != 2 or not all(math.isfinite(b) for b in self.bounds) or self.bounds[0] >= self.bounds[1]:
            raise InputError(f"diagram bounds = {self.bounds!r} must be two finite numbers p_min < p_max")
        if int(self.depth) != self.depth or self.depth < 0:
            raise InputError(f"diagram depth = {self.depth!r} must be an integer >= 0")
        if int(self.max_points) != self.max_points or self.max_points < 2:
            raise InputError(f"diagram max_points = {self.max_points!r} must be an integer >= 2")
        if not self.budget > 0:
            raise InputError(f"diagram budget = {self.budget!r} must be a positive number of seconds (or inf)")
        if int(self.match_points) != self.match_points or not 1 <= self.match_points < self.max_points:
            raise InputError(f"diagram match_points = {self.match_points!r} must be an integer in [1, max_points)")
        if not 0 < self.match_tolerance < 1:
            raise InputError(f"diagram match_tolerance = {self.match_tolerance!r} must lie in (0, 1)")


@dataclass
class DiagramBranch:
    """One branch of the tree; `as_record()` is its JSON form (states are not part of it)."""

    id: int
    parent: int | None = None
    depth: int = 0
    branch_point: int | None = None  # index in the parent's branch_points
    branch_point_value: float | None = None
    mode: int | None = None  # kernel direction at the branch point
    sign: int | None = None
    points: list[dict] = field(default_factory=list)
    branch_points: list[dict] = field(default_factory=list)  # records, each with its "action"
    events: list[dict] = field(default_factory=list)
    stop_reason: str = ""
    mirror_of: int | None = None
    symmetry: int | None = None  # which map sends mirror_of (or duplicate_of) onto this branch
    duplicate_of: int | None = None
    joins: int | None = None  # a reconnection: the known branch (or its image) it runs onto, and stops on
    joins_at: int | None = None  # its first point on that branch
    error: str | None = None
    stream: str | None = None
    states: list = field(default_factory=list, repr=False)  # (u_local, s, p) per point, for matching
    located: list = field(default_factory=list, repr=False)  # the engine's BranchPoints (states kept)
    images: list = field(default_factory=list, repr=False)  # each state's images under the symmetries

    def as_record(self) -> dict:
        kept = [f.name for f in fields(self) if f.repr]  # not the states, kept only while matching
        return io.to_jsonable({name: getattr(self, name) for name in kept})


@dataclass
class Diagram:
    parameter: str
    branches: list[DiagramBranch]
    stop_reason: str  # "complete" or "budget spent"
    not_followed: list[dict]  # branch points left unswitched by the budget: {branch, branch_point}
    seconds: float
    settings: dict

    def as_record(self) -> dict:
        """The tree as plain JSON-able data."""
        return {"parameter": self.parameter, "stop_reason": self.stop_reason, "seconds": self.seconds,
                "not_followed": self.not_followed, "settings": self.settings,
                "branches": [branch.as_record() for branch in self.branches]}

    def write(self, path: Path | str) -> Path:
        """Write the tree as JSON (rank 0, atomically); returns the path."""
        if io.is_root():
            io.write_json(path, self.as_record())
        return Path(path)

    def followed(self) -> list[DiagramBranch]:
        """The branches that are neither mirror images nor duplicates."""
        return [b for b in self.branches if b.mirror_of is None and b.duplicate_of is None]


class _Matched(ConvergenceError):
    """Raised from on_point to stop a branch that runs on a known one (switching records it)."""


def dof_symmetry(problem, image: Callable[[np.ndarray], np.ndarray], tolerance: float = 1e-8,
                 scalars: Callable[[np.ndarray], np.ndarray] | None = None,
                 parameter: Callable[[float], float] | None = None) -> Symmetry:
    """A symmetry of `problem` as a map State -> State: the field value at each dof becomes the value
    at the dof whose coordinates are image(coordinates) (image maps an (n, 3) array to one), each
    block component to itself; `scalars`, `parameter` map those parts (identity by default).

    For a space of scalars or of components the map leaves alone (a reflection of a scalar field).
    Every rank gathers the whole field (fine for the moderate sizes a diagram is drawn on).
    Raises InputError if some image is not a dof of the space (the mesh lacks the symmetry).
    """
    V = problem.u.function_space
    index_map, bs = V.dofmap.index_map, V.dofmap.index_map_bs
    n = index_map.size_local
    comm = problem.comm
    x = V.tabulate_dof_coordinates()[:n]
    everywhere = np.concatenate(comm.allgather(x))
    scale = max(1.0, float(np.abs(everywhere).max()))
    key = {tuple(np.round(c / (tolerance * scale)).astype(np.int64)): i for i, c in enumerate(everywhere)}
    target = np.round(image(x) / (tolerance * scale)).astype(np.int64)
    source = [key.get(tuple(c), -1) for c in target]
    if comm.allreduce(int(sum(i < 0 for i in source))):
        raise InputError("symmetry image is not a dof of the function space: the mesh lacks this symmetry")
    source = np.repeat(np.array(source, dtype=np.int64) * bs, bs) + np.tile(np.arange(bs), n)

    def apply(state: State) -> State:
        values = np.concatenate(comm.allgather(state.u.getArray(readonly=True)))
        u = state.u.copy()
        u.setArray(values[source])
        s = state.s.copy() if scalars is None else np.asarray(scalars(state.s), dtype=float)
        p = state.p if parameter is None else float(parameter(state.p))
        return State(u, s, p)

    return apply


class _Matcher:
    """Distances of points to known branches and their images, in the weighted norm."""

    def __init__(self, problem, settings: DiagramSettings, symmetries: Sequence[Symmetry]):
        self.comm = problem.comm
        self.weight = settings.continuation.field_weight / problem.size()
        self.symmetries = list(symmetries)
        self.tolerance = settings.match_tolerance * settings.switch.amplitude
        self.known: list[tuple[int, int | None, tuple]] = []  # (branch id, symmetry or None, arrays)
        self.template: State | None = None  # a State of the problem's layout, to apply the symmetries to

    @staticmethod
    def arrays(states) -> tuple:
        return (np.array([u for u, _, _ in states]), np.array([s for _, s, _ in states]),
                np.array([p for _, _, p in states]))

    def images(self, point: tuple) -> list[tuple]:
        """The point's image under each symmetry."""
        u, s, p = point
        state = self.template.copy()
        state.u.setArray(u)
        state.s, state.p = np.array(s, dtype=float), p
        images = []
        for symmetry in self.symmetries:
            image = symmetry(state)
            images.append(_snapshot(image))
            image.destroy()
        state.destroy()
        return images

    def add(self, branch: DiagramBranch) -> None:
        """Make a finished branch (and its images) known, unless it is a copy of one known already."""
        if not branch.states or branch.mirror_of is not None or branch.duplicate_of is not None:
            return
        if any(known == branch.id for known, _, _ in self.known):
            return
        self.known.append((branch.id, None, self.arrays(branch.states)))
        images = [self.images(point) for point in branch.states]
        for k in range(len(self.symmetries)):
            self.known.append((branch.id, k, self.arrays([image[k] for image in images])))

    def distance(self, point: tuple, arrays: tuple) -> float:
        """The weighted distance from point (u, s, p) to the polyline through `arrays`."""
        u, s, p = point
        U, S, P = arrays
        a = (U - u, S - s, P - p)  # known points relative to the point
        if len(P) == 1:
            local = np.array([np.sum(a[0] ** 2)])
            total = self.comm.allreduce(local)
            return float(np.sqrt(self.weight * total[0] + np.sum(a[1] ** 2) + a[2][0] ** 2))
        d = (np.diff(U, axis=0), np.diff(S, axis=0), np.diff(P))
        head = tuple(x[:-1] for x in a)
        local = np.concatenate([np.sum(head[0] * d[0], axis=1), np.sum(d[0] ** 2, axis=1), np.sum(head[0] ** 2, axis=1)])
        total = self.comm.allreduce(local)
        k = len(P) - 1
        ad = self.weight * total[:k] + np.sum(head[1] * d[1], axis=1) + head[2] * d[2]
        dd = self.weight * total[k:2 * k] + np.sum(d[1] ** 2, axis=1) + d[2] ** 2
        aa = self.weight * total[2 * k:] + np.sum(head[1] ** 2, axis=1) + head[2] ** 2
        t = np.clip(-ad / np.where(dd > 0, dd, 1.0), 0.0, 1.0)  # the foot of the point on each segment
        squared = aa + 2 * t * ad + t ** 2 * dd
        return float(np.sqrt(max(0.0, squared.min())))

    def match(self, points: list[tuple], own: DiagramBranch | None = None) -> tuple[int, int | None] | None:
        """(branch id, symmetry) of the first known branch every point lies on, identity first; with
        `own` (the branch the points end), also its own earlier points' images (a branch that runs
        through a symmetric state onto its own mirror image)."""
        for identity in (True, False):
            for branch, symmetry, arrays in self.known:
                if (symmetry is None) != identity:
                    continue
                if all(self.distance(point, arrays) <= self.tolerance for point in points):
                    return branch, symmetry
        earlier = len(own.states) - 2 * len(points) if own is not None else 0
        if earlier < 1:
            return None
        candidates = [(None, own.states[:earlier])]  # a closed loop, then its images
        candidates += [(k, [image[k] for image in own.images[:earlier]]) for k in range(len(self.symmetries))]
        for symmetry, states in candidates:
            arrays = self.arrays(states)
            if all(self.distance(point, arrays) <= self.tolerance for point in points):
                return own.id, symmetry
        return None


def _snapshot(state: State) -> tuple:
    return state.u.getArray(readonly=True).copy(), np.array(state.s, dtype=float), float(state.p)


def _is_fold(point, folds: list[dict], tolerance: float) -> bool:
    return any(abs(point.value - fold["value"]) <= tolerance * (1.0 + abs(point.value)) for fold in folds)


def _fill(branch: DiagramBranch, engine_branch, parameter: str, fold_tolerance: float) -> None:
    """Copy a continued branch's points, events and branch points into the diagram's record."""
    branch.points = [{"continued": parameter, **asdict(point)} for point in engine_branch.points]
    branch.events = [{"kind": e.kind, "test": e.test, "after_point": e.index, "value": e.value, **e.record}
                     for e in engine_branch.events]
    folds = [event for event in branch.events if event["kind"] == "fold"]
    branch.located = list(engine_branch.branch_points)
    branch.branch_points = []
    for point in branch.located:
        action = "fold" if _is_fold(point, folds, fold_tolerance) else "pending"
        branch.branch_points.append({**point.as_record(), "action": action})
    branch.stop_reason = engine_branch.stop_reason


def bifurcation_diagram(problem, parameter: str, settings: DiagramSettings, symmetries: Sequence[Symmetry] = (),
                        folder: Path | str | None = None) -> Diagram:
    """The bifurcation diagram of `problem` in `parameter`, from the problem's current state (the
    parameter's current value must lie in settings.bounds), by recursive branch switching.

    symmetries   maps State -> State of the problem's symmetry group (without the identity):
                 a new branch that is the image of a known one is recorded as `mirror_of` it
    folder       if given, one JSON-lines stream per branch there (the start branch's
                 `branch-0.jsonl`, a switched one's `branch-<parent>.<branch point>.<mode>.<sign>.jsonl`,
                 named in each branch's `stream`) and the tree so far as `diagram.json`, rewritten
                 after every branch point

    Returns the Diagram; raises ConvergenceError only if the start branch cannot be continued.
    """
    clock = time.perf_counter()
    base = replace(settings.continuation, max_steps=settings.max_points - 1)
    fold_tolerance = math.sqrt(base.event_tolerance)
    folder = None if folder is None else Path(folder)
    stability = (ConfirmedStability if settings.confirm else StabilitySolver)(problem, settings.stability)
    matcher = _Matcher(problem, settings, symmetries)
    branches: list[DiagramBranch] = []
    not_followed: list[dict] = []
    record_settings = io.to_jsonable({"bounds": list(settings.bounds), "depth": settings.depth,
                                      "max_points": settings.max_points, "budget": None if math.isinf(settings.budget) else settings.budget,
                                      "match_points": settings.match_points,
                                      "match_tolerance": settings.match_tolerance, "confirm": settings.confirm,
                                      "continuation": asdict(base), "switch": asdict(settings.switch),
                                      "stability": asdict(settings.stability)})

    def stream(branch_id: int):
        return None if folder is None else folder / f"branch-{branch_id}.jsonl"

    def diagram(stop_reason: str) -> Diagram:
        return Diagram(parameter, branches, stop_reason, not_followed, time.perf_counter() - clock, record_settings)

    def save() -> None:
        if folder is not None:
            diagram("running").write(folder / "diagram.json")

    def spent() -> bool:
        return time.perf_counter() - clock > settings.budget

    # -- the start branch ------------------------------------------------------------
    root = DiagramBranch(0, stream=None if folder is None else stream(0).name)

    def collect(system, point, state):
        if matcher.template is None:
            matcher.template = state.copy()
        root.states.append(_snapshot(state))

    try:
        engine_branch = continuation(problem, parameter, settings.bounds, base, [Fold()], stream(0), True,
                                     stability=stability, on_point=collect)
    except BaseException:
        stability.destroy()
        raise
    _fill(root, engine_branch, parameter, fold_tolerance)
    branches.append(root)
    matcher.add(root)
    save()

    # -- breadth first: every branch point of every followed branch of depth < settings.depth --
    stop_reason = "complete"
    queue = [root]
    while queue:
        parent = queue.pop(0)
        if parent.depth >= settings.depth:
            for record in parent.branch_points:
                if record["action"] == "pending":
                    record["action"] = "depth limit"
            continue
        for index, (point, record) in enumerate(zip(parent.located, parent.branch_points)):
            if record["action"] != "pending":
                continue
            if spent():
                record["action"] = "budget spent"
                not_followed.append({"branch": parent.id, "branch_point": index})
                stop_reason = "budget spent"
                continue
            children = _switch_at(problem, parent, index, point, settings, base, stability, matcher, branches,
                                  stream, spent, fold_tolerance)
            if record["action"] == "pending":  # else _switch_at said why it could not switch
                record["action"] = "switched" if children else "not entered"
            record["children"] = [child.id for child in children]
            for child in children:
                if child.error and child.error.startswith("budget spent"):
                    stop_reason = "budget spent"
                if child.mirror_of is None and child.duplicate_of is None and child.branch_points:
                    queue.append(child)
            save()
    for branch in branches:  # the kept states have served; free the memory before returning
        branch.states, branch.images = [], []
    stability.destroy()
    matcher.template.destroy()
    result = diagram(stop_reason)
    if folder is not None:
        result.write(folder / "diagram.json")
    return result


def _switch_at(problem, parent: DiagramBranch, index: int, point, settings: DiagramSettings,
               base: ContinuationSettings, stability, matcher: _Matcher, branches: list, stream, spent,
               fold_tolerance: float) -> list[DiagramBranch]:
    """Every branch entered at the parent's branch point `index`, identified against the known ones."""
    k = settings.match_points
    started: list[DiagramBranch] = []

    def on_point(system, engine_point, state):
        if engine_point.index == 0:
            if started:  # the previous branch is complete: its sibling may be its mirror image
                matcher.add(started[-1])
            started.append(DiagramBranch(len(branches) + len(started), parent.id, parent.depth + 1, index,
                                         point.value))
        branch = started[-1]
        branch.states.append(_snapshot(state))
        branch.images.append(matcher.images(branch.states[-1]))
        if engine_point.index == 0 and spent():
            raise _Matched("budget spent: no new branch started")
        if len(branch.states) < k:
            return
        found = matcher.match(branch.states[-k:], own=branch)
        if found is None:
            return
        known, symmetry = found
        if len(branch.states) == k:
            if symmetry is None:
                branch.duplicate_of = known
            else:
                branch.mirror_of, branch.symmetry = known, symmetry
            raise _Matched(f"{'duplicate of' if symmetry is None else 'mirror image of'} branch {known}")
        branch.joins, branch.joins_at, branch.symmetry = known, len(branch.states) - k, symmetry
        raise _Matched(f"runs onto branch {known}" + ("" if symmetry is None else f" (image {symmetry})")
                       + f" from its point {branch.joins_at}")

    name = None
    if stream(0) is not None:
        name = str(stream(0).parent / f"branch-{parent.id}.{index}.{{mode}}.{{sign}}.jsonl")
    try:
        switched = switch(problem, point, settings.bounds, base, settings.switch, stability=stability,
                          events=[Fold()], stream=name, keep_event_states=True, on_point=on_point,
                          record_failures=True)
    except ConvergenceError as error:  # the kernel itself is unusable (a mode along the tangent)
        parent.branch_points[index]["action"] = f"not switched: {error}"
        log.warning("branch %d, branch point %d not switched: %s", parent.id, index, error)
        return []
    children = []
    entered = iter(started)
    for result in switched:
        if not result.branch.points:  # not entered: no point, nothing to identify
            log.info("branch %d, branch point %d, mode %d, sign %+d not entered: %s", parent.id, index,
                     result.mode, result.sign, result.error)
            continue
        child = next(entered)
        child.mode, child.sign = result.mode, result.sign
        _fill(child, result.branch, point.parameter, fold_tolerance)
        if result.error is not None:
            child.error = result.error
            if child.mirror_of is not None or child.duplicate_of is not None:
                child.stop_reason = "matched"
            elif child.joins is not None:
                child.stop_reason = "joins a known branch"
            else:
                child.stop_reason = "budget spent" if "budget" in result.error else "error"
        if name is not None:
            child.stream = Path(name.format(mode=result.mode, sign="plus" if result.sign > 0 else "minus")).name
        branches.append(child)
        children.append(child)
        matcher.add(child)
        log.info("branch %d from branch %d (bp %d, mode %d, sign %+d): %d points, %s", child.id, parent.id, index,
                 child.mode, child.sign, len(child.points), child.error or child.stop_reason)
    return children


def plot_diagram(diagram: Diagram, y: str, x: str | None = None, ax=None):
    """A matplotlib Figure of `y` against `x` (default the continued parameter), any parameter,
    scalar, functional or observable name: stable stretches solid, unstable dashed (from each
    point's n_unstable), switched branch points marked, duplicates left out, and a branch whose
    mirror image was found drawn once and labelled as the pair. Returns the Figure."""
    import matplotlib

    if ax is None:
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        figure, ax = plt.subplots(figsize=(6.0, 4.0))
    else:
        figure = ax.figure
    x = x or diagram.parameter

    def value(record: dict, name: str) -> float:
        for group in ("parameters", "scalars", "functionals", "observables"):
            if name in record.get(group, {}):
                return float(record[group][name])
        raise InputError(f"plot_diagram: {name!r} is no parameter, scalar, functional or observable of the diagram")

    mirrors = {b.mirror_of: b.id for b in diagram.branches if b.mirror_of is not None}
    colours = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]
    for number, branch in enumerate(diagram.followed()):
        if not branch.points:
            continue
        colour = colours[number % len(colours)]
        xs = np.array([value(p, x) for p in branch.points])
        ys = np.array([value(p, y) for p in branch.points])
        unstable = np.array([(p["stability"] or {}).get("n_unstable", 0) > 0 for p in branch.points])
        label = f"branch {branch.id}" + (f" and its mirror {mirrors[branch.id]}" if branch.id in mirrors else "")
        start = 0
        for end in range(1, len(xs) + 1):  # one line per stretch of equal stability
            if end == len(xs) or unstable[end] != unstable[start]:
                stop = min(end + 1, len(xs))
                ax.plot(xs[start:stop], ys[start:stop], color=colour, linestyle="--" if unstable[start] else "-",
                        label=label)
                label = None
                start = end
        marked = [bp for bp in branch.branch_points if bp["action"] != "fold"]
        if marked:
            ax.plot([value(bp, x) for bp in marked], [value(bp, y) for bp in marked], "o", color=colour,
                    markerfacecolor="none")
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    ax.legend(fontsize="small")
    return figure
