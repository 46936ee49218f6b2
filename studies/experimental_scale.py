"""The granular problem at experimental size: a 2D domain of about 1e6 unknowns, through its first
branch point and onto the cluster branch, through that branch's fold, on every rank of the launch.

fig3, Gamma = 0.9, P1 at 4 cells per particle diameter (`--quick`: 2e4 unknowns), on one of two
domains (`--domain`):

* `rectangle` (the default): the rectangle of sides L = 228 and 0.6 L (1,002,111 unknowns), whose
  first Neumann mode is cos(pi x/L);
* `half-disk`: the half-disk of diameter 371 (about 1e6 unknowns on gmsh's triangles), whose first
  mode is cos(theta) J_1(k r) with k = j'_11/a (a the radius): a cluster where the diameter meets
  the rim.

The homogeneous branch is continued in f from 0.79 with its eigenvalues at every point up to
midway between its first and second branch points as the dispersion relation places them, and
the first is located. Its corrector's solves are iterative (FGMRES and hypre BoomerAMG, the
bordered strategy `krylov`), through the branch point; the eigen-analysis's shift-and-invert is a
factorisation, which fits in memory here. The cluster branch that leaves the branch point (one of
the two mirror halves) is followed down in f to its fold and stopped at its first point past it,
without eigen-solves on the way; its corrector factorises, as `branches --solver auto` does
wherever that fits (on the rectangle's cluster states near the branch point the iterative solves
fell back to a factorisation 16 times in 25 minutes, two of them after 1000 FGMRES iterations).
Its unstable count is then computed at its first point and on either side of its fold.

What the domain must reproduce:
* the rectangle: the modes of its branch do not depend on y, so its states are those of the
  interval of length L. The same run on the interval with the same cell size and with half of
  it gives the branch point and the fold to within the discretisation error;
* the half-disk: the same run on the same half-disk at twice and four times the cell size, whose
  branch points and folds converge towards it at P1's rate h^2 (the differences shrink by 4
  per halving) and whose branch points tend to the dispersion relation's at j'_11/a.

Reported: the unknowns, the peak memory of each rank, the time of every Newton iteration (the
corrector's, tangents and event location included) and of every eigen-solve, the Krylov
iterations at every point, each branch's time, and PETSc's events (set-up, solves, communication)
of each stage. The JSON holds all of it; the plot shows the branches in (f, P) beside the
references', and the Krylov iterations per point. The first state past the fold is written as
fold.xdmf/.h5 for ParaView.
"""
from __future__ import annotations

import logging
import math
import sys
import time
from dataclasses import replace

from mpi4py import MPI
from petsc4py import PETSc

from bifurcation import io
from bifurcation.continuation import ContinuationSettings
from bifurcation.errors import ConvergenceError
from bifurcation.eigen import StabilitySettings, StabilitySolver
from bifurcation.linear_solvers import LinearSolverSettings
from bifurcation.newton import load_field
from bifurcation.switching import ConfirmedStability
from forms.parameters import preset
from forms.phase_separated import CONTINUATION, SWITCH, first_branch_point, follow
from forms.spatial import Domain, finite_size_spinodal, mode_wavenumber, spatial_model
from studies._common import parse_arguments, save
from studies.bench_scaling import half_disk, peak_memory, rectangle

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
        memory[name] = peak_memory()  # the peak so far: where it grows, that stage set it
    started = time.perf_counter()
    push("mesh")
    model = spatial_model(params, domain, F_START, GAMMA)
    pop("mesh")
    problem = model.problem
    unknowns = problem.size() + 1
    setup = time.perf_counter() - started
    (k_first, multiplicity, label), (k_second, _, _) = domain.neumann_modes(2)
    if multiplicity != 1:
        raise RuntimeError(f"the {domain.shape}'s first mode {label} is not simple")
    first, second = (finite_size_spinodal(params, k) for k in (k_first, k_second))
    log.info("%s, L = %g, %d cells: %d unknowns on %d rank(s); first branch point (%s) expected at f = %.10f, "
             "the next at %.10f", domain.shape, domain.length, domain.cells, unknowns, MPI.COMM_WORLD.size, label,
             first, second)
    eigen = StabilitySolver(problem, StabilitySettings(nev=NEV, linear_solver=LinearSolverSettings("direct")))
    settings = ContinuationSettings(step=0.02, max_step=0.05, linear_solver=corrector)
    push("homogeneous")
    homogeneous, point = first_branch_point(model, (F_START, 0.5 * (first + second)), eigen, settings,
                                            on_point=_Progress())
    pop("homogeneous")
    k_found = mode_wavenumber(model, point.modes[0].u)
    log.info("branch point at f = %.12f (dispersion relation %.12f), its mode's wavenumber %.8f (%.8f); "
             "%d points, %.1f s", point.value, first, k_found, k_first, len(homogeneous.points),
             homogeneous.seconds["total"])
    eigen.destroy()  # its factorisation (some 2 GB per rank at 1e6 unknowns) is not needed on the way
    record = {
        "shape": domain.shape, "dim": domain.dim, "length": domain.length,
        "width": domain.rect_width if domain.shape == "rectangle" else None, "cell_size": domain.length / domain.cells,
        "cells": domain.cells, "unknowns": unknowns, "ranks": MPI.COMM_WORLD.size, "corrector": corrector.strategy,
        "switched_corrector": switched_corrector.strategy,
        "setup_s": setup,
        "dispersion_branch_point_f": first, "branch_point_f": point.value,
        "mode_wavenumber": {"neumann": k_first, "found": k_found},
        "homogeneous": _branch_record(homogeneous),
        "eigen_solve_s": {"homogeneous_mean": homogeneous.seconds.get("eigen_eigen", 0.0)
                          / max(homogeneous.counts.get("eigen_solves", 0), 1)},
    }
    push("switched")
    try:
        (phase,) = follow(model, point, (F_LOW, point.value), replace(CONTINUATION, linear_solver=switched_corrector),
                          switch_settings=replace(SWITCH, signs=(1,)), stability=False, keep_states=True,
                          directions=(0,), on_point=_Progress(stop_past_fold=True))
        failure = None
    except ConvergenceError as error:
        phase, failure = None, str(error)
    finally:
        pop("switched")
    branch = None if phase is None else phase.switched.branch
    if phase is not None and (not phase.folds or branch.stop_reason != "on_point"):
        failure = phase.switched.error or f"the cluster branch did not turn at a fold above f = {F_LOW} " \
                                          f"({branch.stop_reason})"
    if failure is not None:
        # what was computed is kept: the homogeneous branch, its branch point, the points before the failure
        log.error("the cluster branch was not followed to its fold: %s", failure)
        record["switched"] = {"error": failure, **({} if branch is None else _branch_record(branch))}
    else:
        past = len(branch.points) - 1  # the first point past the fold, and the last before it
        log.info("fold at f = %.10f, p = %.10f (between points %d and %d); the branch %.1f s", phase.folds[0]["f"],
                 phase.folds[0]["p"], past - 1, past, branch.seconds["total"])
        record["switched"] = {**_branch_record(branch), "folds": phase.folds, "first_past_fold": past, "error": None}
        push("eigen_switched")
        record["spectra"] = _cluster_stability(model, phase, past)
        pop("eigen_switched")
        record["eigen_solve_s"]["switched"] = [s["seconds"] for s in record["spectra"]]
        if fold_file is not None:
            _write_state(model, phase.states[past], fold_file)
    record.update({"peak_memory": peak_memory(), "peak_memory_after": memory, "total_s": time.perf_counter() - started})
    if phase is not None:
        phase.destroy()
    point.destroy()
    for bp in homogeneous.branch_points[1:]:
        bp.destroy()
    return record


def _cluster_stability(model, phase, past: int) -> list[dict]:
    """The unstable count at the cluster branch's first point and on either side of its fold."""
    # a solver of its own, its count changes confirmed by fresh solves: warm-started from the gas's
    # modes or from a state far along the branch, a window can hold a spurious eigenvalue
    eigen = ConfirmedStability(model.problem, StabilitySettings(nev=NEV, linear_solver=LinearSolverSettings("direct")))
    spectra = [dict(_stability_at(model, eigen, phase.states[i]), point=i) for i in (0, past - 1, past)]
    eigen.destroy()
    return spectra


def _write_state(model, state, path) -> None:
    """`state` as an XDMF/HDF5 pair for ParaView, its f as the time and as field data."""
    from bifurcation.fields import FieldSeries

    series = FieldSeries(path, model.mesh, {"zeta": model.zeta_expression()}, time="f", constants=("f",))
    load_field(model.problem, state.u, state.s)
    series.write(float(state.p), {"f": float(state.p)})
    series.close()


def _branch_record(branch) -> dict:
    return {"f": branch.values("f").tolist(), "p": branch.values("p").tolist(),
            "newton_iterations": [p.newton_iterations for p in branch.points],
            "krylov_iterations": [p.krylov_iterations for p in branch.points],
            "newton_reason": [p.newton_reason for p in branch.points],
            "newton_residual": [p.newton_residual for p in branch.points],
            "seconds": dict(branch.seconds), "counts": dict(branch.counts), "points": len(branch.points),
            "point_seconds": [p.seconds for p in branch.points],
            "seconds_per_newton_iteration": _per_iteration(branch),
            "n_unstable": [None if p.stability is None else p.stability["n_unstable"] for p in branch.points]}


def _references(domain: Domain) -> list[Domain]:
    """What `domain`'s branch point and fold are checked against (see the module's doc)."""
    if domain.shape == "rectangle":
        return [Domain(dim=1, shape="interval", length=domain.length, cells=cells, degree=1)
                for cells in (domain.cells, 2 * domain.cells)]
    return [replace(domain, cells=round(domain.cells / coarsening)) for coarsening in (2, 4)]


def _keep(out, data: dict) -> None:
    """The runs so far as out/experimental_scale.json, marked incomplete (the final write replaces it)."""
    if out is not None and io.is_root():
        io.write_json(out / "experimental_scale.json", {**data, "complete": False})


def _label(run_record: dict, cell_size: float) -> str:
    ratio = run_record["cell_size"] / cell_size
    size = "h" if abs(ratio - 1) < 1e-3 else (f"{ratio:.0f}h" if ratio > 1 else f"h/{1 / ratio:.0f}")
    return f"{run_record['shape']}, {size}"


def compute(quick: bool, shape: str = "rectangle", out=None) -> dict:
    PETSc.Log.begin()
    stages = _stages()
    plane = (rectangle if shape == "rectangle" else half_disk)(2e4 if quick else 1e6)
    krylov, direct = LinearSolverSettings("krylov"), LinearSolverSettings("direct")
    data = {"gamma": GAMMA, "shape": shape, "runs": []}
    main = run(plane, krylov, direct, stages, None if out is None else out / "fold.xdmf")
    main["petsc_events"] = {name: _events(stage) for name, stage in stages.items()}
    data["runs"].append(main)
    for reference in _references(plane):
        _keep(out, data)  # the 1e6 run is an hour's work: a kill during its references must not lose it
        data["runs"].append(run(reference, direct, direct))
    h = main["cell_size"]
    labels = [_label(r, h) for r in data["runs"]]
    folded = [(label, r["switched"]["folds"][0]) for label, r in zip(labels, data["runs"]) if r["switched"]["error"] is None]
    data["comparison"] = {
        "branch_point_f": {**{label: r["branch_point_f"] for label, r in zip(labels, data["runs"])},
                           "dispersion": main["dispersion_branch_point_f"]},
        "fold_f": {label: fold["f"] for label, fold in folded},
        "fold_p": {label: fold["p"] for label, fold in folded},
    }
    if shape != "rectangle":
        # on meshes at h, 2h, 4h an error c h^q makes successive differences in the ratio 2^q
        for quantity, found in data["comparison"].items():
            if all(label in found for label in labels):
                fine, medium, coarse = (found[label] for label in labels)
                found["observed_order"] = math.log2(abs((coarse - medium) / (medium - fine)))
    for quantity, found in data["comparison"].items():
        log.info("%s: %s", quantity, ", ".join(f"{where} {value:.10f}" for where, value in found.items()))
    data["complete"] = True
    return data


def plot(data: dict):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, (branches, krylov) = plt.subplots(1, 2, figsize=(11, 4.2))
    main = data["runs"][0]
    h = main["cell_size"]
    for run_record, style in zip(data["runs"], ("-", "--", ":")):
        label = _label(run_record, h)
        if run_record is main:
            label += f", {main['unknowns']:,} unknowns, {main['ranks']} rank(s)"
        switched = run_record["switched"]
        if "p" in switched:
            branches.plot(switched["f"], switched["p"], style,
                          label=label if switched["error"] is None else label + " (stopped before its fold)")
    if main["switched"]["error"] is None:
        fold = main["switched"]["folds"][0]
        branches.plot([fold["f"]], [fold["p"]], "ko", label=f"fold ({main['shape']})")
    branches.set_xlabel("filling fraction f")
    branches.set_ylabel("pressure P")
    branches.set_title(f"cluster branch from the first branch point, Gamma = {data['gamma']:g}")
    if branches.get_legend_handles_labels()[0]:
        branches.legend(fontsize=8)
    for name, marker in (("homogeneous", "s"), ("switched", "o")):
        its = main[name].get("newton_iterations", [])
        solver = main["corrector" if name == "homogeneous" else "switched_corrector"]
        krylov.plot(range(len(its)), its, marker + "-", label=f"{name} branch ({solver}): Newton iterations")
    its = main["homogeneous"]["krylov_iterations"]
    if any(its):
        krylov.plot(range(len(its)), its, "s:", label="homogeneous branch: Krylov iterations")
    krylov.set_yscale("log")  # a stalled point's thousands of Krylov iterations beside a few Newton ones
    krylov.set_xlabel("point")
    krylov.set_ylabel("iterations since the previous point")
    krylov.set_title(f"the correctors on the {main['shape']}")
    krylov.legend(fontsize=8)
    figure.tight_layout()
    return figure


def main(argv=None) -> dict:
    args = parse_arguments("experimental_scale", __doc__, argv, lambda parser: parser.add_argument(
        "--domain", choices=("rectangle", "half-disk"), default="rectangle", help="the domain (default rectangle)"))
    if MPI.COMM_WORLD.rank == 0:
        args.out.mkdir(parents=True, exist_ok=True)
    MPI.COMM_WORLD.barrier()
    data = compute(args.quick, args.domain, args.out)
    save(args.out, "experimental_scale", data, {"experimental_scale.png": plot(data)})
    failures = [run_record["switched"]["error"] for run_record in data["runs"] if run_record["switched"]["error"]]
    if failures:
        raise SystemExit(f"experimental_scale: {len(failures)} cluster branch(es) not followed to a fold (in the JSON): "
                         + "; ".join(failures))
    return data


if __name__ == "__main__":
    main(sys.argv[1:])
