"""The 1D bifurcation diagram of a box: the homogeneous branch and its n-front branches, each with
its stability on the whole box. `diagram(params, domain, settings)` returns a GranularDiagram.

The tree. The root (branch 0) is the homogeneous state of [0, L] continued in f, its spectrum
at every point and its branch points located; the n-th is where cos(n pi x/L) turns unstable
(checked against the dispersion relation). From each, for n = 1 to `fronts`, the two halves of
the pitchfork are the n-front branches (depth 1), with parent 0, the branch point's index, the
kernel direction 0 and sign +1 or -1. At depth 2 the n-front branches' own branch points on the
whole box (changes of their unstable count that are neither their fold nor an eigenvalue sinking
below the resolution floor) are bracketed between two points and recorded; they are not
switched at.

How an n-front branch is computed. By reflection, not by switching on [0, L]:

* On [0, L] a mode-n state's coarsening modes have eigenvalues of order exp(-d/xi) (d the width
  of the layers between fronts, xi the gas decay length): its branch is nearly singular all
  along, and followed there from the branch point it wanders between folds or creeps through
  tiny ones (the corrector cannot tell the branch from its neighbours at 1e-8).
* A mode-n state on [0, L] is the one-front state of [0, L/n] mirrored n - 1 times (the
  no-flux walls are the mirror symmetry; the mean and the pressure are unchanged). On [0, L/n]
  that state's branch is well conditioned: the box has no second front to trade mass with. So
  the branch of [0, L/n] (cells/n cells, the same degree) is followed from its first branch
  point, which is the whole box's n-th (the same discrete eigenvalue, compared in the record),
  through its fold to f_stop (`forms.phase_separated.follow`, one sign), and each of its points
  is unfolded onto [0, L] (`forms.reflection.Unfolding`, exact: the dofs are images of each
  other) and analysed there: n_unstable, marginal and floor (`bifurcation.eigen`), the largest
  eigenvalues and the number of fronts.
* The sub-box state with its cluster at x = L/n unfolds to sign +1, its mirror image (cluster at
  x = 0) to sign -1: for even n these are two different states (for n = 2 a centred cluster, and
  clusters at both walls); for odd n they are mirror images under x -> L - x, and sign -1 is
  recorded as `mirror_of` sign +1 (no points of its own). So the tree holds each branch once,
  matched up to the box's symmetry by construction rather than by comparing states.

Why not the generic recursive diagram (`bifurcation.diagram.bifurcation_diagram`) on [0, L]:
it would follow the nearly singular branches there, which is what this module avoids; its
homogeneous branch and branch points are what the root here is, and the tree's records
(parent, branch point, direction, sign, mirror_of) are the same.

Why the eigen-solve's target is 0.01 and not 0: the coarsening eigenvalue of clusters at both
walls falls to round-off (1e-15) as they grow; shift-and-invert at an eigenvalue that close is
singular to working precision and returned spurious eigenvalues of order one to a hundred (L =
100, f > 0.85, both KLU and the confirmed solver); at 0.01 the spectrum nearest zero is clean
and the tiny eigenvalue is reported as marginal.

Output with `out`: `branch_<id>.jsonl` (one line per point, streamed), `branch_<id>.xdmf` (zeta and
f at every point on [0, L]; time: the point's index, since f turns at the fold). With `records`
(`bifurcation.checkpoint.Records`) every finished branch is saved, and a resumed run restores it.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from bifurcation import io
from bifurcation.errors import ConvergenceError, InputError
from forms.parameters import ModelParameters, ParameterError

__all__ = ["DiagramSettings", "GranularBranch", "GranularDiagram", "diagram", "count_fronts", "default_cells",
           "states_at"]

log = logging.getLogger(__name__)
SUB_BOX_START = 0.01  # how far below its branch point a sub-box's homogeneous branch starts


def _stability_settings():
    from forms.phase_separated import STABILITY as base

    return replace(base, target=0.01)


@dataclass(frozen=True)
class DiagramSettings:
    """What `diagram` computes; each setting is the command-line option of the same name.

    depth        0: the homogeneous branch; 1: and its n-front branches; 2: and their own branch
                 points on [0, L], bracketed (0 <= depth <= 2)
    fronts       the n-front branches for n = 1 .. fronts (the homogeneous branch is continued up
                 to halfway between the branch points of modes fronts and fronts + 1)
    f_start      the homogeneous branch starts here (below its first branch point)
    f_stop       every n-front branch is followed up to f_stop
    f_low        and down to f_low (their folds lie below their branch points)
    max_points   points per branch at most
    """

    depth: int = 2
    fronts: int = 4
    f_start: float = 0.78
    f_stop: float = 0.97
    f_low: float = 0.6
    max_points: int = 400

    def __post_init__(self):
        for option, value in (("--f-start", self.f_start), ("--f-stop", self.f_stop), ("--f-low", self.f_low)):
            if not 0 < value < 1:
                raise InputError(f"{option} {value!r} is outside the allowed range: 0 < f < 1")
        if not self.f_low < self.f_start < self.f_stop:
            raise InputError(f"--f-low {self.f_low!r}, --f-start {self.f_start!r} and --f-stop {self.f_stop!r} "
                             "must increase (f-low < f-start < f-stop)")
        for option, value, low, high in (("--depth", self.depth, 0, 2), ("--fronts", self.fronts, 1, 64),
                                         ("--max-points", self.max_points, 2, 10**6)):
            if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
                raise InputError(f"{option} {value!r} is outside the allowed range: an integer, {low} to {high}")


def default_cells(length: float, fronts: int, per_diameter: int = 4) -> int:
    """The fewest cells, at least per_diameter per particle diameter, that every n <= fronts divides
    (the n-front branch is followed on [0, L/n] with cells/n cells)."""
    multiple = math.lcm(*range(1, fronts + 1))
    return multiple * max(1, math.ceil(per_diameter * length / multiple))


@dataclass
class GranularBranch:
    """One branch of the tree; `as_record()` is its JSON form. Per point (lists): f, p, n_unstable,
    marginal, floor, fronts, eigenvalues (the largest real parts on [0, L]), eps_min, f_gas."""

    id: int
    kind: str  # "homogeneous" or "fronts"
    fronts: int = 0  # n of an n-front branch (0: homogeneous)
    parent: int | None = None
    depth: int = 0
    branch_point: int | None = None  # index among the parent's branch points
    branch_point_value: float | None = None
    direction: int | None = None
    sign: int | None = None
    mirror_of: int | None = None
    symmetry: str | None = None
    points: dict = field(default_factory=dict)
    branch_points: list = field(default_factory=list)
    folds: list = field(default_factory=list)
    stop_reason: str = ""
    error: str | None = None
    seconds: dict = field(default_factory=dict)
    stream: str | None = None
    fields: str | None = None
    sub_box: dict | None = None  # where the branch was followed: length, cells, its branch point's f

    def as_record(self) -> dict:
        return io.to_jsonable(asdict(self))

    @classmethod
    def from_record(cls, record: dict) -> "GranularBranch":
        return cls(**{f.name: record[f.name] for f in fields(cls)})


@dataclass
class GranularDiagram:
    params: ModelParameters
    domain: object
    settings: DiagramSettings
    branches: list[GranularBranch]
    timing: dict
    ranks: int
    model: object = field(default=None, repr=False)  # the model of [0, L] (with keep_states)
    kept: dict = field(default_factory=dict, repr=False)  # n -> (sub-box model, its PhaseSeparatedBranch)

    def as_record(self) -> dict:
        """The tree as JSON-able data: parameter, domain, settings, branches, timing, ranks."""
        d = self.domain
        return io.to_jsonable({"parameter": "f", "gamma": self.params.gamma, "params": self.params.as_dict(),
                               "domain": {"dim": d.dim, "shape": d.shape, "length": d.length, "cells": d.cells,
                                          "degree": d.degree},
                               "settings": asdict(self.settings), "ranks": self.ranks, "timing": self.timing,
                               "branches": [b.as_record() for b in self.branches]})

    def followed(self) -> list[GranularBranch]:
        """The branches with points of their own (mirror images left out)."""
        return [b for b in self.branches if b.mirror_of is None]

    def destroy(self) -> None:
        for _, phase in self.kept.values():
            phase.destroy()
        self.kept = {}


def count_fronts(model, u) -> int:
    """The number of fronts of a 1D state: sign changes along x of the local filling 1/zeta less the
    midpoint of its extremes (0 on a homogeneous state)."""
    from forms.phase_separated import gathered_profile

    _, us = gathered_profile(model, u)
    eps = np.exp(us) if model.unknown == "log" else us - 1.0
    filling = 1.0 / (1.0 + eps)
    low, high = float(filling.min()), float(filling.max())
    if high - low <= 1e-12 * high:
        return 0
    above = filling > 0.5 * (low + high)
    return int(np.count_nonzero(above[1:] != above[:-1]))


def diagram(params: ModelParameters, domain, settings: DiagramSettings = DiagramSettings(), *,
            out: Path | str | None = None, records=None, keep_states: bool = False, comm=None) -> GranularDiagram:
    """The diagram of the 1D box `domain` at the params' Gamma (see the module's doc).

    out: folder of the streams and field files; records: a `bifurcation.checkpoint.Records` (finished
    branches restored from it, new ones saved to it); keep_states: keep the model of [0, L] and every
    sub-box branch with its states, for `states_at`. Raises InputError for bad input (naming the
    option), ConvergenceError where the homogeneous branch or a sub-box's branch point cannot be found.
    """
    from mpi4py import MPI

    from forms.spatial import finite_size_spinodal, spatial_model

    comm = MPI.COMM_WORLD if comm is None else comm
    if domain.dim != 1 or domain.shape != "interval":
        raise InputError("the diagram is for the 1D interval (--length, --cells, --degree)")
    multiple = math.lcm(*range(1, settings.fronts + 1))
    if domain.cells % multiple:
        raise InputError(f"--cells {domain.cells} is not allowed with --fronts {settings.fronts}: it must be a multiple "
                         f"of {multiple} (the n-front branch is followed on [0, L/n] with cells/n cells), e.g. "
                         f"{default_cells(domain.length, settings.fronts)}")
    try:
        first = finite_size_spinodal(params, math.pi / domain.length)
    except ParameterError as error:
        raise InputError(error.for_option(f"--{error.name}")) from None
    if not settings.f_start < first:
        raise InputError(f"--f-start {settings.f_start:g} must lie below the box's first branch point (the dispersion "
                         f"relation's f = {first:.6g}): the homogeneous state must be stable there")
    out = None if out is None else Path(out)
    started = time.perf_counter()
    try:
        full = spatial_model(params, domain, settings.f_start, comm=comm)
    except ParameterError as error:
        raise InputError(error.for_option(f"--{error.name}")) from None
    # seconds: continuation (the homogeneous branches, the sub-boxes' to their branch points, and the
    # sub-box branches), eigen (the eigen-solves on [0, L]), switching (entering the sub-box branches),
    # unfolding (the maps, fronts, streams and fields); restored: branches taken from --resume
    timing = {"continuation_s": 0.0, "eigen_s": 0.0, "switching_s": 0.0, "unfolding_s": 0.0, "restored": 0}
    result = GranularDiagram(params, domain, settings, [], timing, comm.size, full if keep_states else None)

    def restored(name: str) -> GranularBranch | None:
        record = None if records is None or keep_states else records.get(name)
        if record is not None:
            timing["restored"] += 1
        return None if record is None else GranularBranch.from_record(record)

    def save(branch: GranularBranch) -> None:
        if records is not None:
            records.save(str(branch.id), branch.as_record())

    root = restored("0")
    if root is None:
        root = _homogeneous(full, params, settings, out, timing)
        save(root)
    result.branches.append(root)
    log.info("homogeneous branch: %d points, branch points at f = %s", len(root.points["f"]),
             ", ".join(f"{bp['f']:.8f} (mode {bp['mode']})" for bp in root.branch_points))
    if settings.depth >= 1:
        for index, bp in enumerate(root.branch_points):
            n = bp["mode"]
            if not 1 <= n <= settings.fronts:
                continue
            ids = (len(result.branches), len(result.branches) + 1)
            pair = [restored(str(i)) for i in ids]
            if None in pair:
                pair = _n_front(full, params, domain, settings, n, index, bp, ids, out, timing, result, keep_states)
                for branch in pair:
                    save(branch)
            result.branches.extend(pair)
    timing["total_s"] = time.perf_counter() - started
    return result


def _series(out, name: str, model, time_kind: str):
    from bifurcation.fields import FieldSeries

    if out is None:
        return None
    return FieldSeries(out / name, model.mesh, {"zeta": model.zeta_expression()}, time=time_kind, constants=("f",))


def _homogeneous(full, params, settings: DiagramSettings, out, timing: dict) -> GranularBranch:
    """The root: the homogeneous branch of [0, L] with its spectrum and branch points, each named by
    the Neumann mode whose dispersion-relation branch point is nearest."""
    from bifurcation.continuation import ContinuationSettings, continuation
    from bifurcation.eigen import StabilitySolver
    from forms.spatial import finite_size_spinodal

    length = full.domain.length
    analytic = [finite_size_spinodal(params, n * math.pi / length) for n in range(1, settings.fronts + 3)]
    stop = min(settings.f_stop, 0.5 * (analytic[settings.fronts - 1] + analytic[settings.fronts]))
    stability = StabilitySolver(full.problem, _stability_settings())
    series = _series(out, "branch-0.xdmf", full, "f")
    fronts = []

    def on_point(system, point, state):
        f = point.parameters["f"]
        fronts.append(count_fronts(full, state.u))
        if series is not None:
            series.write(f, {"f": f})
        log.info("homogeneous: f = %.10f  p = %.8g  unstable %d", f, point.functionals["p"], point.stability["n_unstable"])

    started = time.perf_counter()
    try:
        branch = continuation(full.problem, "f", (settings.f_start, stop),
                              ContinuationSettings(step=0.01, max_step=0.01, max_steps=settings.max_points - 1),
                              stability=stability, stream=None if out is None else out / "branch-0.jsonl",
                              on_point=on_point)
    finally:
        stability.destroy()
        if series is not None:
            series.close()
    seconds = time.perf_counter() - started
    eigen = branch.seconds.get("eigen_eigen", 0.0) + branch.seconds.get("eigen_assemble", 0.0)
    timing["continuation_s"] += seconds - eigen
    timing["eigen_s"] += eigen
    points = _columns(branch.points, fronts)
    branch_points = []
    for bp in branch.branch_points:
        mode = 1 + int(np.argmin([abs(f - bp.value) for f in analytic]))
        branch_points.append({"f": bp.value, "p": bp.record["functionals"]["p"], "kind": bp.kind, "mode": mode,
                              "f_analytic": analytic[mode - 1], "n_unstable_before": bp.count_before,
                              "n_unstable_after": bp.count_after,
                              "action": "followed by reflection" if mode <= settings.fronts and settings.depth >= 1
                              else "depth limit" if settings.depth < 1 else "beyond --fronts"})
    return GranularBranch(0, "homogeneous", 0, stop_reason=branch.stop_reason, points=points,
                          branch_points=branch_points, seconds={"total_s": seconds},
                          stream=None if out is None else "branch-0.jsonl",
                          fields=None if out is None else "branch-0.xdmf")


def _columns(points, fronts: list[int]) -> dict:
    """Per-point lists of an engine branch's points (with stability)."""
    stability = [p.stability for p in points]
    return {"f": [p.parameters["f"] for p in points], "p": [p.functionals["p"] for p in points],
            "n_unstable": [s["n_unstable"] for s in stability], "marginal": [s["marginal"] for s in stability],
            "floor": [s["floor"] for s in stability], "fronts": fronts,
            "eigenvalues": [s["eigenvalues_re"][:3] for s in stability],
            "eps_min": [p.observables["eps_min"] for p in points],
            "f_gas": [1.0 / (1.0 + p.observables["eps_max"]) for p in points]}


def _n_front(full, params, domain, settings: DiagramSettings, n: int, index: int, bp: dict, ids: tuple, out,
             timing: dict, result: GranularDiagram, keep_states: bool) -> list[GranularBranch]:
    """The two halves of the pitchfork at the root's branch point `index` (mode n), followed on
    [0, L/n] and unfolded onto [0, L] (see the module's doc)."""
    from bifurcation.eigen import StabilitySolver
    from forms import phase_separated as ps
    from forms.spatial import Domain, finite_size_spinodal, spatial_model

    started = time.perf_counter()
    length = domain.length / n
    # the sub-box's first branch point is the box's n-th: its homogeneous branch starts just below it
    start = max(settings.f_start, bp["f"] - SUB_BOX_START)
    sub = spatial_model(params, Domain(1, "interval", length, None, domain.cells // n, domain.degree),
                        start, comm=full.mesh.comm)
    first, second = (finite_size_spinodal(params, k * math.pi / length) for k in (1, 2))
    stability = StabilitySolver(sub.problem, ps.STABILITY)
    try:
        _, point = ps.first_branch_point(sub, (start, 0.5 * (first + second)), stability)
    finally:
        stability.destroy()
    homogeneous = time.perf_counter() - started
    log.info("%d-front branch: followed on [0, %g] from its branch point at f = %.10f (the box's: %.10f)", n, length,
             point.value, bp["f"])
    continued = replace(ps.CONTINUATION, max_steps=settings.max_points - 1)
    (phase,) = ps.follow(sub, point, (settings.f_low, settings.f_stop), continued,
                         switch_settings=replace(ps.SWITCH, signs=(1,)), stability=False, keep_states=True)
    point.destroy()
    followed = time.perf_counter() - started - homogeneous
    continuation_seconds = phase.branch.seconds.get("total", 0.0)
    timing["continuation_s"] += homogeneous + continuation_seconds
    timing["switching_s"] += followed - continuation_seconds
    folds = [{"f": fold["f"], "p": fold["p"]} for fold in phase.folds]
    fold_after = [e.index for e in phase.branch.events_of("fold")]
    sub_box = {"length": length, "cells": domain.cells // n, "branch_point": point.value,
               "branch_point_difference": point.value - bp["f"], "points": len(phase.rows),
               "stop_reason": phase.branch.stop_reason, "seconds": {"homogeneous_s": homogeneous, "followed_s": followed}}
    pair = []
    for sign, flip in ((1, False), (-1, True)):
        branch = GranularBranch(ids[len(pair)], "fronts", n, 0, 1, index, bp["f"], 0, sign, folds=folds,
                                stop_reason=phase.branch.stop_reason, error=phase.switched.error, sub_box=sub_box)
        if flip and n % 2 == 1:
            branch.mirror_of, branch.symmetry = ids[0], "x -> L - x"
            branch.stop_reason = "mirror image"
        else:
            _unfold(full, sub, phase, n, flip, branch, settings, fold_after, out, timing)
        pair.append(branch)
    if keep_states:
        result.kept[n] = (sub, phase)
    else:
        phase.destroy()
    return pair


def _unfold(full, sub, phase, n: int, flip: bool, branch: GranularBranch, settings: DiagramSettings,
            fold_after: list[int], out, timing: dict) -> None:
    """Every point of the sub-box branch unfolded onto [0, L] and analysed there: fills branch.points
    (and at depth 2 its branch points), streams and writes the fields."""
    from bifurcation.continuation import JsonLines
    from bifurcation.eigen import StabilitySolver
    from bifurcation.newton import load_field
    from forms.reflection import Unfolding

    started = time.perf_counter()
    unfolding = Unfolding(sub, full, n, flip)
    solver = StabilitySolver(full.problem, _stability_settings())  # its own: warm starts from this branch only
    name = f"branch-{branch.id}"
    writer = JsonLines(None if out is None else out / f"{name}.jsonl")
    series = _series(out, f"{name}.xdmf", full, "index")
    columns = {key: [] for key in ("f", "p", "n_unstable", "marginal", "floor", "fronts", "eigenvalues", "eps_min",
                                   "f_gas")}
    eigen = 0.0
    try:
        for i, (state, row) in enumerate(zip(phase.states, phase.rows)):
            unfolded = unfolding(state)
            load_field(full.problem, unfolded.u, unfolded.s)
            full.problem.set_parameter("f", unfolded.p)
            spectrum = solver.compute()
            values = {"f": row["f"], "p": row["p"], "n_unstable": spectrum.n_unstable, "marginal": spectrum.marginal,
                      "floor": spectrum.floor, "fronts": count_fronts(full, unfolded.u),
                      "eigenvalues": [float(v.real) for v in spectrum.eigenvalues[:n + 1]],
                      "eps_min": row["eps_min"], "f_gas": row["f_gas"]}
            unfolded.destroy()
            for key, value in values.items():
                columns[key].append(value)
            writer.write({"type": "point", "branch": branch.id, "index": i, **values})
            if series is not None:
                series.write(float(i), {"f": row["f"]})
            log.info("%d-front branch, sign %+d: f = %.10f  p = %.8g  unstable %d%s", n, branch.sign, row["f"], row["p"],
                     spectrum.n_unstable, " (marginal)" if spectrum.marginal else "")
        eigen = sum(solver.seconds.values())  # its assembly and solves
    finally:
        solver.destroy()
        writer.close()
        if series is not None:
            series.close()
    seconds = time.perf_counter() - started
    timing["eigen_s"] += eigen
    timing["unfolding_s"] += seconds - eigen
    branch.points = columns
    branch.seconds = {"unfold_and_eigen_s": seconds, "eigen_s": eigen}
    if out is not None:
        branch.stream, branch.fields = f"{name}.jsonl", f"{name}.xdmf"
    if settings.depth >= 2:
        branch.branch_points = _changes(columns, fold_after)


def _changes(columns: dict, fold_after: list[int]) -> list[dict]:
    """Where the unstable count on [0, L] changes between consecutive points: at the fold (the sub-box's
    eigenvalue crossing), where an eigenvalue sinks below or rises above the resolution floor, or else
    a branch point of the whole box, bracketed by the two points."""
    changes = []
    counts, marginal, f = columns["n_unstable"], columns["marginal"], columns["f"]
    for i in range(1, len(counts)):
        if counts[i] == counts[i - 1]:
            continue
        kind = ("fold" if i - 1 in fold_after else "floor" if marginal[i] or marginal[i - 1] else "branch_point")
        changes.append({"kind": kind, "after_point": i - 1, "between": [f[i - 1], f[i]],
                        "n_unstable_before": counts[i - 1], "n_unstable_after": counts[i],
                        "action": "bracketed, not switched" if kind == "branch_point" else kind})
    return changes


def states_at(result: GranularDiagram, f: float) -> list[tuple[int, object]]:
    """(branch id, State on [0, L]) for every state of the diagram at filling f: the homogeneous one
    and, on every n-front branch (mirror images included), each crossing of f, corrected by Newton at
    f on the sub-box and unfolded. Needs `diagram(..., keep_states=True)`; the States are the caller's."""
    from forms import phase_separated as ps
    from forms.reflection import Unfolding

    if result.model is None:
        raise InputError("states_at needs a diagram computed with keep_states=True")
    full = result.model
    full.set_homogeneous(f)
    homogeneous = ps.solve_at(full, _loaded(full), f)
    found = [(0, homogeneous)]
    for branch in result.branches:
        if branch.kind != "fronts":
            continue
        sub, phase = result.kept[branch.fronts]
        flip = branch.sign < 0
        unfolding = Unfolding(sub, full, branch.fronts, flip)
        rows = phase.rows
        for i in range(len(rows) - 1):
            if (rows[i]["f"] - f) * (rows[i + 1]["f"] - f) > 0 or rows[i + 1]["f"] == f:
                continue
            weight = (f - rows[i]["f"]) / (rows[i + 1]["f"] - rows[i]["f"])
            guess = phase.states[i].copy().scale(1.0 - weight).axpy(weight, phase.states[i + 1])
            corrected = ps.solve_at(sub, guess, f)
            guess.destroy()
            found.append((branch.id, unfolding(corrected)))
            corrected.destroy()
    return found


def _loaded(model):
    from bifurcation.newton import State

    problem = model.problem
    return State(problem.x.copy(), np.array(problem.get_scalars(), dtype=float), problem.get_parameter("f"))

