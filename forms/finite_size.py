"""The phase diagram of a finite box from the PDE: the finite-size spinodal and binodal in (Gamma, f).

On the interval [0, L] the homogeneous branch loses stability at its first branch point, the
mode cos(pi x/L): a pitchfork, by the mirror symmetry x -> L - x. Its curve in (Gamma, f) is
the finite-size spinodal, continued by Moore's system (`bifurcation.fold_curve.branch_point_curve`,
f free, Gamma continued). The cluster branch switched there is subcritical: it turns at a fold,
below which no cluster exists in the box. That fold's curve is the finite-size binodal,
continued by the minimally augmented fold system (`bifurcation.fold_curve.fold_curve`). Both
tend to the bulk curves (`forms.homogeneous.spinodal`, `forms.area_rule.binodal`) as L grows.

In 2D the same two curves belong to the domain's first Neumann mode. On the rectangle
[0, L] x [0, W] (W < L) it is the stripe cos(pi x/L), whose branch is the interval's cluster
extruded along y: both curves equal the interval's of length L up to the discretisation (the
stripe is also a solution of the 1D problem). On
the half-disk it is cos(theta), a cluster at the curved wall.

Both curves are started at one Gamma inside [gamma_min, gamma_max] and continued each way to
the bounds; they are sampled on a grid of Gamma values, each located on the curve as an event
(`bifurcation.events.Crossing`: one corrector solve of the curve's system at that Gamma), so the
box's curves and the bulk's share their abscissae. Codimension-2 points: on the branch-point curve, where the
pitchfork's cubic coefficient vanishes (`DegeneratePitchfork`: it turns from sub- to
supercritical, and the fold curve of the cluster branch ends there); on the fold curve, cusps
(`Cusp`) and turns in Gamma (`Fold("turn")`: where it meets the branch-point curve at a degenerate
pitchfork it turns back along the fold curve of the mirror-image branch). An event whose location
fails is reported with its bracket (`located` false).
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from bifurcation.continuation import ContinuationSettings
from bifurcation.eigen import StabilitySolver
from bifurcation.errors import ConvergenceError, InputError
from bifurcation.events import Crossing, Fold
from bifurcation.fold_curve import Cusp, DegeneratePitchfork, branch_point_curve, fold_curve
from bifurcation.switching import switch
from forms import phase_separated as ps
from forms.area_rule import binodal
from forms.homogeneous import spinodal
from forms.parameters import ModelParameters
from forms.spatial import Domain, SpatialModel, finite_size_spinodal, spatial_model

__all__ = ["FiniteSizeSettings", "FiniteSizeDiagram", "finite_size_diagram", "first_pitchfork", "gamma_grid"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FiniteSizeSettings:
    """The Gamma range and its sampling, the curves' continuation steps (in the weighted arclength),
    and the resolution check (both curves again on half the cells; `FiniteSizeDiagram.resolution`)."""

    gamma_min: float = 0.7
    gamma_max: float = 1.1
    points: int = 21  # Gamma values of the grid, both ends included
    step: float = 0.02
    max_step: float = 0.3
    max_steps: int = 400
    spinodal: bool = True
    binodal: bool = True
    # both curves again on half the cells: a grid value that moves by more than the tolerance
    # (or that the coarse curves do not reach) is listed as unresolved
    resolution_check: bool = True
    resolution_tolerance: float = 1e-3

    def __post_init__(self):
        if not (math.isfinite(self.gamma_min) and math.isfinite(self.gamma_max) and self.gamma_min < self.gamma_max):
            raise InputError(f"--gamma-min {self.gamma_min!r} and --gamma-max {self.gamma_max!r}: "
                             "need finite values with gamma-min < gamma-max")
        if not 3 <= self.points <= 10000:
            raise InputError(f"--points {self.points!r} is outside the allowed range: 3 <= points <= 10000")
        if not (math.isfinite(self.resolution_tolerance) and self.resolution_tolerance > 0):
            raise InputError(f"--resolution-tol {self.resolution_tolerance!r} is outside the allowed range: "
                             "resolution-tol > 0")


@dataclass
class FiniteSizeDiagram:
    """The curves on the grid (`gamma` lists the located Gamma values; NaN where a curve has no point)."""

    domain: Domain
    gamma: np.ndarray
    spinodal: dict  # gamma, f, p (lists)
    binodal: dict
    bulk: dict  # gamma, spinodal, binodal (f of the 0D curves)
    codim2: list[dict] = field(default_factory=list)
    stops: list[dict] = field(default_factory=list)  # curve legs that ended before their bound, and why
    resolution: dict = field(default_factory=dict)  # the check on half the cells (`_resolution`); empty if skipped
    timing: dict = field(default_factory=dict)
    counts: dict = field(default_factory=dict)

    def as_json(self) -> dict:
        d = self.domain
        domain = {"dim": d.dim, "shape": d.shape, "length": d.length, "cells": d.cells, "degree": d.degree}
        if d.shape == "rectangle":
            domain["width"] = d.rect_width
        # a grid value a curve does not reach (past the critical point, beyond where a leg stopped,
        # listed in `stops`) is null: JSON has no NaN
        return {"domain": domain, **{name: _nulls(getattr(self, name)) for name in ("spinodal", "binodal", "bulk")},
                "codim2": self.codim2, "stops": self.stops, "resolution": _nulls(self.resolution), "timing": self.timing}


def _nulls(curve: dict) -> dict:
    """The curve's lists with None for each NaN."""
    return {key: [None if isinstance(v, float) and math.isnan(v) else v for v in values] if isinstance(values, list)
            else values for key, values in curve.items()}


def gamma_grid(settings: FiniteSizeSettings) -> tuple[np.ndarray, float]:
    """The grid of Gamma values and the start of the curves: the midpoint of the grid's middle
    interval (a start on a grid value would hide that value's sign change from the events)."""
    grid = np.linspace(settings.gamma_min, settings.gamma_max, settings.points)
    middle = (settings.points - 1) // 2
    return grid, 0.5 * (grid[middle] + grid[middle + 1])




def _sample(curves, grid: np.ndarray) -> dict:
    """{gamma, f, p} at the grid: located crossings inside, the curves' end points on the bounds; the
    first pass of a curve at a grid value counts (a fold curve that turns in Gamma, at a
    degenerate pitchfork, comes back along its mirror image)."""
    found = {}
    for curve in curves:
        for event in curve.events_of("gamma"):
            index = int(np.argmin(np.abs(grid - event.value)))
            found.setdefault(index, (event.value, event.record["parameters"]["f"], event.record["functionals"]["p"]))
        for point in curve.points:
            hits = np.nonzero(grid == point.parameters["gamma"])[0]
            if hits.size:
                found.setdefault(int(hits[0]), (point.parameters["gamma"], point.parameters["f"], point.functionals["p"]))
    rows = [found.get(i, (float(g), math.nan, math.nan)) for i, g in enumerate(grid)]
    return {"gamma": [r[0] for r in rows], "f": [r[1] for r in rows], "p": [r[2] for r in rows]}


def _codim2(curves, kinds: tuple[str, ...], name: str) -> list[dict]:
    """The located events of `kinds` on the curves, and those whose location failed (with the
    bracket of Gamma that holds them, f and p of the point before it)."""
    found = [{"kind": event.kind, "curve": name, "gamma": event.record["parameters"]["gamma"],
              "f": event.record["parameters"]["f"], "p": event.record["functionals"]["p"], "located": True}
             for curve in curves for event in curve.events if event.kind in kinds]
    for curve in curves:
        for miss in curve.unlocated:
            if miss["kind"] in kinds:
                before = curve.points[miss["after_point"]]
                found.append({"kind": miss["kind"], "curve": name, "gamma": float(np.mean(miss["between"])),
                              "between": miss["between"], "f": before.parameters["f"], "p": before.functionals["p"],
                              "located": False, "reason": miss["reason"]})
    return found


def _both_ways(run, start_gamma: float, settings: FiniteSizeSettings, problem, name: str, stops: list):
    """The curve continued from start_gamma up to gamma_max and down to gamma_min (two Branches).
    A leg that stops (its corrector fails at the minimum step) keeps its points; why it stopped
    is appended to `stops`."""
    curves = []
    for direction in (1, -1):
        problem.set_parameter("gamma", start_gamma)
        cont = ContinuationSettings(step=settings.step, max_step=settings.max_step, max_steps=settings.max_steps,
                                    direction=direction, prefix="bif_fold_")
        try:
            curve = run(cont)
            reason = None if curve.stop_reason == "parameter bound" else curve.stop_reason
        except ConvergenceError as error:
            curve, reason = error.branch, str(error)
        if reason is not None:
            gamma = curve.points[-1].parameters["gamma"] if curve.points else start_gamma
            log.warning("the %s curve stopped at Gamma = %.10g: %s", name, gamma, reason)
            stops.append({"curve": name, "direction": direction, "gamma": gamma, "reason": reason})
        curves.append(curve)
    return curves


def _bulk(params: ModelParameters, gamma) -> dict:
    """The 0D curves on the grid: one vectorised call each (NaN where a curve has no point, e.g. beyond
    the critical point), value by value only if the vectorised call refuses some Gamma of the grid."""
    def safe(compute, g):
        try:
            return np.asarray(compute(g), dtype=float)
        except (InputError, ConvergenceError):
            if np.ndim(g) == 0:
                return np.asarray(math.nan)
            return np.array([np.ravel(safe(compute, value))[0] for value in g])
    gamma = np.asarray(gamma, dtype=float)
    curves = {"spinodal": lambda g: spinodal(params, g).f, "binodal": lambda g: binodal(params, g).f_gas}
    return {"gamma": gamma.tolist(), **{name: np.ravel(safe(compute, gamma)).tolist() for name, compute in curves.items()}}


def first_pitchfork(model: SpatialModel, start: float):
    """The first branch point of the homogeneous branch of `model`, continued in f from `start`
    (below the finite-size spinodal) to halfway to the second Neumann mode's branch point (the
    dispersion relation's: nothing beyond is needed); returns the `BranchPoint`, its state and
    kernel kept. Raises ConvergenceError unless it is the first mode's pitchfork (0 -> 1 unstable)."""
    params, gamma = model.params, model.problem.get_parameter("gamma")
    first, second = (finite_size_spinodal(params, k, gamma) for k, _, _ in model.domain.neumann_modes(2))
    stability = StabilitySolver(model.problem, ps.STABILITY)
    try:
        _, point = ps.first_branch_point(model, (start, 0.5 * (first + second)), stability)
    finally:
        stability.destroy()
    if (point.count_before, point.count_after, point.kind) != (0, 1, "pitchfork"):
        raise ConvergenceError(f"the first branch point at f = {point.value:.10g} is a {point.kind} with the unstable "
                               f"count {point.count_before} -> {point.count_after}, not the first mode's pitchfork")
    return point


def finite_size_diagram(params: ModelParameters, domain: Domain, settings: FiniteSizeSettings = FiniteSizeSettings(),
                        comm=None) -> FiniteSizeDiagram:
    """Both curves on `domain` over the Gamma grid of `settings`; returns the diagram.

    The domain's first Neumann mode must be simple and its branch point a pitchfork: the interval
    (cos(pi x/L), the cluster at a wall), the rectangle (the stripe cos(pi x/L): the interval's
    cluster, extruded), the half- and quarter-disks (cos(theta), cos(2 theta)); not the whole disk,
    whose first mode is double (InputError). At the start Gamma: the homogeneous branch is continued in f from 0.005 below the bulk
    spinodal to its first branch point (the unstable count 0 -> 1, a pitchfork), whose curve is
    then continued; the cluster branch switched there (sign +1: the cluster at x = 0; the other
    sign is its mirror image) is followed down to its first fold, whose curve is continued.
    Raises ConvergenceError if the first branch point is not a simple pitchfork of the first
    mode, or the switched branch has no fold (a supercritical pitchfork at the start Gamma).
    """
    k = domain.neumann_modes(2)
    if k[0][1] != 1 or abs(k[1][0] - k[0][0]) <= 1e-9 * k[0][0]:
        raise InputError(f"--domain {domain.shape}: its first Neumann mode ({k[0][2]}) is not simple, and a "
                         "branch-point curve needs a simple one (a rectangle: --width other than --length; "
                         "the disk: --domain half-disk)")
    grid, start_gamma = gamma_grid(settings)
    timing, clock = {}, time.perf_counter()
    bulk_start = float(spinodal(params, start_gamma).f[0])
    if not math.isfinite(bulk_start):
        raise InputError(f"no bulk spinodal at the start Gamma = {start_gamma:g}: raise --gamma-min")
    start = bulk_start - 0.005
    model = spatial_model(params, domain, start, start_gamma, comm=comm)
    problem = model.problem
    point = first_pitchfork(model, start)
    timing["branch_point_s"] = time.perf_counter() - clock
    crossings = [Crossing(float(g), "gamma") for g in grid]
    counts = {}
    clock = time.perf_counter()
    result = FiniteSizeDiagram(domain, grid, {}, {}, _bulk(params, grid), timing=timing, counts=counts)
    timing["bulk_s"] = time.perf_counter() - clock

    def curve(name: str, run, kinds: tuple[str, ...]) -> dict:
        """The curve `name` both ways from the start, sampled on the grid; its counts, codim-2 points, time."""
        clock = time.perf_counter()
        curves = _both_ways(run, start_gamma, settings, problem, name, result.stops)
        counts[name] = {key: sum(c.counts.get(key, 0) for c in curves) for key in ("assemble_J", "factor", "solve")}
        counts[name]["points"] = sum(len(c.points) for c in curves)
        result.codim2.extend(_codim2(curves, kinds, name))
        timing[f"{name}_s"] = time.perf_counter() - clock
        return _sample(curves, grid)

    bounds = (grid[0], grid[-1])
    if settings.spinodal:
        result.spinodal = curve("spinodal", lambda cont: branch_point_curve(
            problem, point, "gamma", bounds, cont, events=[*crossings, DegeneratePitchfork()]), ("degenerate_pitchfork",))
    if settings.binodal:
        clock = time.perf_counter()
        problem.set_parameter("gamma", start_gamma)
        settings_switch = replace(ps.SWITCH, signs=(1,))
        (switched,) = switch(problem, point, (0.5 * start, point.value + 0.01), ps.CONTINUATION, settings_switch,
                             events=[Fold()], keep_event_states=True, directions=(0,))
        folds = switched.branch.events_of("fold")
        if not folds:
            raise ConvergenceError(f"the cluster branch switched at f = {point.value:.10g}, Gamma = {start_gamma:g} "
                                   f"has no fold (a supercritical pitchfork): no finite-size binodal there")
        fold = folds[0]
        timing["switch_s"] = time.perf_counter() - clock
        result.binodal = curve("binodal", lambda cont: fold_curve(
            problem, fold, "gamma", bounds, cont, events=[*crossings, Cusp(), Fold("turn")]), ("cusp", "turn"))
        fold.state.destroy()
    if settings.resolution_check:
        clock = time.perf_counter()
        result.resolution = _resolution(params, domain, settings, result, comm)
        timing["resolution_check_s"] = time.perf_counter() - clock
    timing["total_s"] = sum(timing.values())
    return result


def _resolution(params: ModelParameters, domain: Domain, settings: FiniteSizeSettings, fine: FiniteSizeDiagram,
                comm) -> dict:
    """Both curves recomputed on half the cells: per curve the change of f at each grid value
    (NaN where either resolution has no value) and the grid values that are `unresolved`: those
    whose f moves by more than the tolerance, or that only one resolution reaches. At the
    elements' rate (4 for P2, 2 for P1) the finer curve's own error is the change over 15 (P2)
    or 3 (P1); a change far beyond that rate, or a value that comes and goes, is a front or a
    curve the mesh does not follow."""
    cells = domain.cells // 2
    check = {"cells": cells, "tolerance": settings.resolution_tolerance, "unresolved": []}
    curves = [name for name in ("spinodal", "binodal") if getattr(settings, name)]
    if cells < 2:
        check["failed"] = f"--cells {domain.cells}: too few cells to halve"
    else:
        try:
            coarse = finite_size_diagram(params, replace(domain, cells=cells), replace(settings, resolution_check=False),
                                         comm)
        except ConvergenceError as error:
            check["failed"] = str(error)
    if "failed" in check:
        log.warning("resolution check on %d cells failed: %s; every value is unchecked", cells, check["failed"])
        for name in curves:
            check[name] = [math.nan] * len(fine.gamma)
            check["unresolved"].extend({"curve": name, "gamma": float(g)} for g in fine.gamma)
        return check
    for name in curves:
        f_fine = np.array(getattr(fine, name)["f"], dtype=float)
        f_coarse = np.array(getattr(coarse, name)["f"], dtype=float)
        change = f_fine - f_coarse
        check[name] = change.tolist()
        for gamma, fine_value, coarse_value, moved in zip(fine.gamma, f_fine, f_coarse, change):
            if math.isnan(fine_value) and math.isnan(coarse_value):
                continue  # beyond both curves' reach (past the critical point, a stopped leg)
            if not abs(moved) <= settings.resolution_tolerance:
                check["unresolved"].append({"curve": name, "gamma": float(gamma)})
                log.warning("the %s at Gamma = %.6g is not resolved: on %d cells f = %.6g, on %d f = %.6g; "
                            "rerun with --cells %d", name, gamma, domain.cells, fine_value, cells, coarse_value,
                            2 * domain.cells)
    return check
