"""The granular problem at experimental size: a 2D rectangle of about 1e6 unknowns, through its first
branch point and onto the cluster branch, through that branch's fold, on every rank of the launch.

fig3, Gamma = 0.9, a P1 rectangle of 4 cells per particle diameter, of sides L = 228 and 0.6 L
(1,002,110 unknowns; `--quick`: 2e4). The homogeneous branch is continued in f from 0.79 with
its eigenvalues at every point up to its first branch point, the mode cos(pi x/L), which is
located. Its corrector's solves are iterative (FGMRES and hypre BoomerAMG, the bordered
strategy `krylov`), through the branch point; the eigen-analysis's shift-and-invert is a
factorisation, which fits in memory here. The cluster branch that leaves the branch point (one of
the two mirror halves: the cluster at the wall x = 0) is followed down in f to its fold and
stopped at its first point past it, without eigen-solves on the way; its corrector factorises,
as `branches --solver auto` does wherever that fits (on the cluster states near the branch point
the iterative solves fell back to a factorisation 16 times in 25 minutes at this size, two of
them after 1000 FGMRES iterations). Its unstable count is then computed at its first point and on
either side of its fold.

The modes of this branch do not depend on y, so its states are those of the interval of
length L: the same run on the interval with the same cell size and with half of it gives the
branch point and the fold that the rectangle must reproduce to within the discretisation error.

Reported: the unknowns, the peak memory of each rank, the time of every Newton iteration (the
corrector's, tangents and event location included) and of every eigen-solve, the Krylov
iterations at every point, each branch's time, and PETSc's events (set-up, solves, communication)
of each stage. The JSON holds all of it; the plot shows the branches in (f, P) beside the
interval's, and the Krylov iterations per point. The first state past the fold is written as
fold.xdmf/.h5 for ParaView.
"""
from __future__ import annotations

import logging
import math
import sys
import time
from dataclasses import replace

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

from bifurcation.continuation import ContinuationSettings
from bifurcation.eigen import StabilitySettings, StabilitySolver
from bifurcation.linear_solvers import LinearSolverSettings
from bifurcation.newton import load_field
from bifurcation.switching import ConfirmedStability
from forms.parameters import preset
from forms.phase_separated import CONTINUATION, SWITCH, first_branch_point, follow
from forms.spatial import Domain, finite_size_spinodal, spatial_model
from studies._common import _parse_arguments, save
from studies.bench_scaling import _peak_memory, rectangle

GAMMA, F_START, F_LOW = 0.9, 0.79, 0.6
NEV = 6
# PETSc's events that split a stage into set-up, solves and communication
EVENTS = ("MatAssemblyBegin", "MatAssemblyEnd", "PCSetUp", "PCApply", "KSPSolve", "MatMult", "MatLUFactorSym",
          "MatLUFactorNum", "MatSolve", "EPSSolve", "VecScatterBegin", "VecScatterEnd", "VecNorm", "VecMDot",
          "BuildTwoSided")
log = logging.getLogger(__name__)


def _stages():
    return {name: PETSc.Log.Stage(name) for name in ("mesh", "homogeneous", "switched", "eigen_switched")}


def _events(stage) -> dict:
    """Seconds and counts of EVENTS in `stage`, the largest over the ranks."""
    found = {}
    for name in EVENTS:
        info = PETSc.Log.Event(name).getPerfInfo(stage.id)
        seconds = MPI.COMM_WORLD.allreduce(float(info["time"]), op=MPI.MAX)
        count = MPI.COMM_WORLD.allreduce(int(info["count"]), op=MPI.MAX)
        if count:
            found[name] = {"seconds": seconds, "count": count}
    return found


def _stability_at(model, solver: StabilitySolver, state) -> dict:
    load_field(model.problem, state.u, state.s)
    model.problem.set_parameter("f", state.p)
    started = time.perf_counter()
    record = solver.compute().as_record()
    record.update(f=float(state.p), seconds=time.perf_counter() - started, confirmations=dict(solver.counts))
    log.info("  f = %.8f: unstable %d, eigenvalues nearest zero %s (%.1f s)", state.p, record["n_unstable"],
             ", ".join(f"{v:.3g}" for v in record["eigenvalues_re"][:3]), record["seconds"])
    return record


class _Progress:
    """on_point: logs every point, and with `stop_past_fold` stops the branch at its first point
    past a fold (the first whose tangent in f points the other way than the branch's first)."""

    def __init__(self, stop_past_fold: bool = False):
        self.stop_past_fold, self.first_direction = stop_past_fold, None

    def __call__(self, system, point, state):
        log.info("  point %d: f = %.10f, P = %.10f, %d Newton iterations, %d Krylov iterations, %.1f s", point.index,
                 point.parameters["f"], point.functionals["p"], point.newton_iterations, point.krylov_iterations,
                 point.seconds)
        direction = math.copysign(1.0, point.tangent_parameter)
        if self.first_direction is None:
            self.first_direction = direction
        return False if self.stop_past_fold and direction != self.first_direction else None


def _per_iteration(branch) -> float:
    """Wall seconds of the continuation outside its eigen-solves, per Newton iteration."""
    iterations = sum(point.newton_iterations for point in branch.points)
    outside = branch.seconds.get("total", 0.0) - branch.seconds.get("eigen_eigen", 0.0) \
        - branch.seconds.get("eigen_assemble", 0.0)
    return outside / max(iterations, 1)


def run(domain: Domain, corrector: LinearSolverSettings, switched_corrector: LinearSolverSettings, stages=None,
        fold_file=None) -> dict:
    """The homogeneous branch to its first branch point (its solves by `corrector`) and the cluster
    branch through its fold (by `switched_corrector`) on `domain`; the record of both (see the
    module's doc)."""
    params = preset("fig3")
    push = (lambda name: stages[name].push()) if stages else (lambda name: None)
    memory = {}

    def pop(name):
        if stages:
            stages[name].pop()
        memory[name] = _peak_memory()  # the peak so far: where it grows, that stage set it
    started = time.perf_counter()
    push("mesh")
    model = spatial_model(params, domain, F_START, GAMMA)
    pop("mesh")
    problem = model.problem
    unknowns = problem.size() + 1
    setup = time.perf_counter() - started
    width = domain.rect_width if domain.dim == 2 else domain.length / 2
    first = finite_size_spinodal(params, math.pi / domain.length)
    second = finite_size_spinodal(params, min(2 * math.pi / domain.length, math.pi / width))  # (2, 0) or (0, 1)
    log.info("%dD, L = %g, %d cells: %d unknowns on %d rank(s); first branch point expected at f = %.10f, "
             "the next at %.10f", domain.dim, domain.length, domain.cells, unknowns, MPI.COMM_WORLD.size, first,
             second)
    eigen = StabilitySolver(problem, StabilitySettings(nev=NEV, linear_solver=LinearSolverSettings("direct")))
    settings = ContinuationSettings(step=0.02, max_step=0.05, linear_solver=corrector)
    push("homogeneous")
    homogeneous, point = first_branch_point(model, (F_START, 0.5 * (first + second)), eigen, settings,
                                            on_point=_Progress())
    pop("homogeneous")
    log.info("branch point at f = %.12f (dispersion relation %.12f), %d points, %.1f s", point.value, first,
             len(homogeneous.points), homogeneous.seconds["total"])
    eigen.destroy()  # its factorisation (some 2 GB per rank at 1e6 unknowns) is not needed on the way
    push("switched")
    (phase,) = follow(model, point, (F_LOW, point.value), replace(CONTINUATION, linear_solver=switched_corrector),
                      switch_settings=replace(SWITCH, signs=(1,)), stability=False, keep_states=True,
                      directions=(0,), on_point=_Progress(stop_past_fold=True))
    pop("switched")
    branch = phase.switched.branch
    values = branch.values("f")
    if not phase.folds or branch.stop_reason != "on_point":
        raise RuntimeError(f"the cluster branch did not turn at a fold above f = {F_LOW} ({branch.stop_reason})")
    past = len(values) - 1  # the first point past the fold, and the last before it
    log.info("fold at f = %.10f, p = %.10f (between points %d and %d); the branch %.1f s", phase.folds[0]["f"],
             phase.folds[0]["p"], past - 1, past, branch.seconds["total"])
    # a solver of its own, its count changes confirmed by fresh solves: warm-started from the gas's
    # modes or from a state far along the branch, a window can hold a spurious eigenvalue
    eigen = ConfirmedStability(problem, StabilitySettings(nev=NEV, linear_solver=LinearSolverSettings("direct")))
    push("eigen_switched")
    chosen = (0, past - 1, past)
    spectra = [dict(_stability_at(model, eigen, phase.states[i]), point=i) for i in chosen]
    pop("eigen_switched")
    if fold_file is not None:
        from bifurcation.fields import FieldSeries

        series = FieldSeries(fold_file, model.mesh, {"zeta": model.zeta_expression()}, time="f", constants=("f",))
        load_field(problem, phase.states[past].u, phase.states[past].s)
        series.write(float(values[past]), {"f": float(values[past])})
        series.close()
    record = {
        "dim": domain.dim, "length": domain.length, "width": None if domain.dim == 1 else domain.rect_width,
        "cells": domain.cells, "unknowns": unknowns, "ranks": MPI.COMM_WORLD.size, "corrector": corrector.strategy,
        "switched_corrector": switched_corrector.strategy,
        "setup_s": setup,
        "dispersion_branch_point_f": first, "branch_point_f": point.value,
        "homogeneous": _branch_record(homogeneous),
        "switched": {**_branch_record(branch), "p": branch.values("p").tolist(), "folds": phase.folds,
                     "first_past_fold": past},
        "spectra": spectra,
        "eigen_solve_s": {"homogeneous_mean": homogeneous.seconds.get("eigen_eigen", 0.0)
                          / max(homogeneous.counts.get("eigen_solves", 0), 1),
                          "switched": [s["seconds"] for s in spectra]},
        "peak_memory": _peak_memory(), "peak_memory_after": memory,
        "total_s": time.perf_counter() - started,
    }
    phase.destroy()
    point.destroy()
    for bp in homogeneous.branch_points[1:]:
        bp.destroy()
    eigen.destroy()
    return record


def _branch_record(branch) -> dict:
    return {"f": branch.values("f").tolist(), "newton_iterations": [p.newton_iterations for p in branch.points],
            "krylov_iterations": [p.krylov_iterations for p in branch.points],
            "newton_reason": [p.newton_reason for p in branch.points],
            "newton_residual": [p.newton_residual for p in branch.points],
            "seconds": dict(branch.seconds), "counts": dict(branch.counts), "points": len(branch.points),
            "point_seconds": [p.seconds for p in branch.points],
            "seconds_per_newton_iteration": _per_iteration(branch),
            "n_unstable": [None if p.stability is None else p.stability["n_unstable"] for p in branch.points]}


def compute(quick: bool, out=None) -> dict:
    PETSc.Log.begin()
    stages = _stages()
    plane = rectangle(2e4 if quick else 1e6)
    krylov, direct = LinearSolverSettings("krylov"), LinearSolverSettings("direct")
    data = {"gamma": GAMMA, "runs": []}
    rect = run(plane, krylov, direct, stages, None if out is None else out / "fold.xdmf")
    rect["petsc_events"] = {name: _events(stage) for name, stage in stages.items()}
    data["runs"].append(rect)
    for cells in (plane.cells, 2 * plane.cells):
        line = Domain(dim=1, shape="interval", length=plane.length, cells=cells, degree=1)
        data["runs"].append(run(line, direct, direct))
    rect, coarse, fine = data["runs"]
    data["comparison"] = {
        "branch_point_f": {"rectangle": rect["branch_point_f"], "interval_h": coarse["branch_point_f"],
                           "interval_h/2": fine["branch_point_f"], "dispersion": rect["dispersion_branch_point_f"]},
        "fold_f": {"rectangle": rect["switched"]["folds"][0]["f"], "interval_h": coarse["switched"]["folds"][0]["f"],
                   "interval_h/2": fine["switched"]["folds"][0]["f"]},
        "fold_p": {"rectangle": rect["switched"]["folds"][0]["p"], "interval_h": coarse["switched"]["folds"][0]["p"],
                   "interval_h/2": fine["switched"]["folds"][0]["p"]},
    }
    for quantity, found in data["comparison"].items():
        log.info("%s: %s", quantity, ", ".join(f"{where} {value:.10f}" for where, value in found.items()))
    return data


def plot(data: dict):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, (branches, krylov) = plt.subplots(1, 2, figsize=(11, 4.2))
    rect, coarse, fine = data["runs"]
    for run_record, style, label in ((rect, "-", f"rectangle, {rect['unknowns']:,} unknowns, {rect['ranks']} rank(s)"),
                                     (coarse, "--", "interval, the same cell size"),
                                     (fine, ":", "interval, half the cell size")):
        switched = run_record["switched"]
        branches.plot(switched["f"], switched["p"], style, label=label)
    fold = rect["switched"]["folds"][0]
    branches.plot([fold["f"]], [fold["p"]], "ko", label="fold (rectangle)")
    branches.set_xlabel("filling fraction f")
    branches.set_ylabel("pressure P")
    branches.set_title(f"cluster branch from the first branch point, Gamma = {data['gamma']:g}")
    branches.legend(fontsize=8)
    for name, marker in (("homogeneous", "s"), ("switched", "o")):
        its = rect[name]["newton_iterations"]
        solver = rect["corrector" if name == "homogeneous" else "switched_corrector"]
        krylov.plot(range(len(its)), its, marker + "-", label=f"{name} branch ({solver}): Newton iterations")
    its = rect["homogeneous"]["krylov_iterations"]
    krylov.plot(range(len(its)), np.array(its) / 50.0, "s:", label="homogeneous branch: Krylov iterations / 50")
    krylov.set_xlabel("point")
    krylov.set_ylabel("iterations since the previous point")
    krylov.set_title("the correctors on the rectangle")
    krylov.legend(fontsize=8)
    figure.tight_layout()
    return figure


def main(argv=None) -> dict:
    args = _parse_arguments("experimental_scale", __doc__, argv)
    if MPI.COMM_WORLD.rank == 0:
        args.out.mkdir(parents=True, exist_ok=True)
    MPI.COMM_WORLD.barrier()
    data = compute(args.quick, args.out)
    save(args.out, "experimental_scale", data, {"experimental_scale.png": plot(data)})
    return data


if __name__ == "__main__":
    main(sys.argv[1:])
