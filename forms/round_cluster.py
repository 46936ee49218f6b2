"""A round cluster in the centre of a disk, and the curvature correction to the coexistence pressure.

On a disk of radius a the axisymmetric Neumann mode J_0(j'_{0,1} r/a) turns unstable at its own
branch point (after the m = 1 and m = 2 modes); one half of the bifurcating branch puts the dense
phase in the centre (a round cluster in a gas). On small disks (diameter 20 to 40) the command's
switching there follows it; on wider disks that half winds through many folds while its centre
is still far from close packing, so the centred clusters are entered here from the other end:
Newton at fixed f from a close-packed disk in the gas of the area rule (`cluster_guess`), then
continuation in f both ways. The states are symmetric about every diameter and are computed on
the quarter-disk (`forms.spatial.Domain`, shape "quarter-disk"): on the half-disk the cluster
could also slide along the diameter, a mode that only the gas's exponential tails hold at the
wall, and Newton from the guess wandered along it.

The cluster's size is its equimolar radius: the cluster at close packing (1/zeta = 1) and the gas
at the plateau f_gas fill the disk's area A with the mean filling f when the cluster's area is
A (f - f_gas)/(1 - f_gas), so R_c = a sqrt((f - f_gas)/(1 - f_gas)). The front's curvature
1/R_c shifts the coexistence pressure from the flat-front value P* of the area rule, to first
order by an amount proportional to 1/R_c (a smaller cluster needs a higher pressure to coexist
with its gas); `curvature_fit` fits P = P_inf + c_1/R_c + c_2/R_c^2 and extrapolates to the flat
front, P_inf, to be compared with P*.
"""
from __future__ import annotations

import logging
import math
import time
from collections import Counter
from dataclasses import dataclass, replace

import numpy as np

from petsc4py import PETSc

from bifurcation.continuation import continuation
from bifurcation.errors import ConvergenceError
from bifurcation.events import Fold
from bifurcation.linear_solvers import LinearSolverSettings
from bifurcation.newton import State, global_scalar, load_field
from bifurcation.switching import ConfirmedStability
from forms import phase_separated as ps
from forms.parameters import ModelParameters
from forms.spatial import Domain, spatial_model

__all__ = ["RoundCluster", "FlatFront", "flat_front", "cluster_guess", "centred_cluster", "equimolar_radius", "formed",
           "fit_window", "curvature_fit"]

log = logging.getLogger(__name__)


@dataclass
class RoundCluster:
    """The centred-cluster branch: per point f, p, f_gas, eps_min, eps at the centre, R_c."""

    domain: Domain
    start: dict  # f and radius of the guess the branch was entered from
    rows: list[dict]
    folds: list[dict]
    seconds: float
    newton_iterations: int
    unknowns: int
    counts: dict  # the two continuations' solver counts, summed (assemblies, factorisations, solves, ...)
    timings: dict  # and their seconds inside dolfinx/PETSc (assemble, factor, solve)


def equimolar_radius(radius: float, f, f_gas):
    """R_c = a sqrt((f - f_gas)/(1 - f_gas)): the radius of a close-packed disk that, with the gas
    at f_gas around it, gives the mean filling f."""
    f, f_gas = np.asarray(f, dtype=float), np.asarray(f_gas, dtype=float)
    return radius * np.sqrt(np.clip((f - f_gas) / (1.0 - f_gas), 0.0, None))


def _centre_reader(model):
    """A function u -> u at the dof nearest the disk's centre (global): that dof found once."""
    V = model.problem.u.function_space
    n = V.dofmap.index_map.size_local
    distance = np.hypot(*V.tabulate_dof_coordinates()[:n, :2].T) if n else np.array([np.inf])
    i = int(np.argmin(distance))
    comm = model.mesh.comm
    owner = int(np.argmin(comm.allgather(float(distance[i]))))

    def read(u) -> float:
        return comm.bcast(float(u.getArray(readonly=True)[i]) if comm.rank == owner else None, root=owner)

    return read


@dataclass
class FlatFront:
    """A 1D cluster-plus-gas profile u(x) (cluster at x = 0), its front position and pressure."""

    x: np.ndarray
    u: np.ndarray
    front: float  # the equimolar position of the front, L (f - f_gas)/(1 - f_gas)
    p: float


def flat_front(params: ModelParameters, gamma: float, length: float = 100.0, f: float = 0.8) -> FlatFront:
    """The stable 1D one-cluster state at filling f on an interval (P1, 4 cells per diameter,
    `forms.phase_separated.cluster_state`), its cluster at x = 0."""
    model, branch, state = ps.cluster_state(params, length, f, gamma)
    x, u = ps.gathered_profile(model, state.u)
    c = ps.coexistence(model)
    branch.destroy()
    if u[0] > u[-1]:  # the cluster (small u) at x = L: mirror it to x = 0
        x, u = length - x[::-1], u[::-1]
    return FlatFront(x, u, length * (f - c["f_gas"]) / (1.0 - c["f_gas"]), c["p"])


def cluster_guess(model, radius: float, front: FlatFront) -> State:
    """A round cluster of equimolar radius about `radius` at the centre: the flat front's profile
    bent round, u(r) = u_1D(x_front - radius + r) (held at its ends beyond them), and its P."""
    V = model.problem.u.function_space
    n = V.dofmap.index_map.size_local
    x = V.tabulate_dof_coordinates()[:n]
    r = np.hypot(x[:, 0], x[:, 1])
    u = model.problem.x.duplicate()
    u.getArray()[:n] = np.interp(front.front - radius + r, front.x, front.u)
    u.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
    return State(u, np.array([math.log(front.p)]), 0.0)


def centred_cluster(params: ModelParameters, diameter: float, cells: int, degree: int, gamma: float,
                    radius: float, bounds: tuple[float, float] = (0.5, 0.97), max_steps: int = 200,
                    stability: bool = False, front: FlatFront | None = None,
                    linear_solver: LinearSolverSettings | None = None) -> RoundCluster:
    """The branch of centred round clusters on the quarter-disk of this diameter, through the state
    with a cluster of about `radius`: that state by Newton at fixed f from `cluster_guess` (the 1D
    front bent round, `front`, computed here if not given; the f of the guess), then continued in
    f both ways (folds located) within `bounds`, each way at most max_steps points. Shrinking, the
    cluster passes a fold (the smallest cluster that can coexist with its gas, the critical
    nucleus) and goes on smaller and unstable; growing, it fills the disk."""
    started = time.perf_counter()
    domain = Domain(2, "quarter-disk", diameter, None, cells, degree)
    model = spatial_model(params, domain, 0.8, gamma)
    guess = cluster_guess(model, radius, front or flat_front(params, gamma))
    load_field(model.problem, guess.u, guess.s)
    f_guess = global_scalar(model.problem, model.problem.functional_forms("filling")[0])
    if not min(bounds) < f_guess < max(bounds):
        raise ConvergenceError(f"a cluster of radius {radius:g} on a disk of diameter {diameter:g} has f = {f_guess:.6g}, "
                               f"outside {bounds}")
    state = ps.solve_at(model, State(guess.u, guess.s, f_guess), f_guess,
                        {"max_iterations": 60, "step_tolerance": 1e-11, "divergence_factor": 1e3})
    centre = _centre_reader(model)
    observables = model.problem.observables()
    if not centre(state.u) <= math.log(observables["eps_min"]) + 1e-9 < math.log(observables["eps_max"]) - 3:
        # a cluster below the critical nucleus's size dissolves: Newton finds the homogeneous gas
        raise ConvergenceError(f"Newton from a cluster of radius {radius:g} at f = {f_guess:.6g} did not find a centred "
                               f"cluster (eps from {observables['eps_min']:.3g} to {observables['eps_max']:.3g}); "
                               "start from a larger radius")
    a = diameter / 2
    halves, folds, iterations = [], [], 0
    counts, timings = Counter(), Counter()
    for direction in (-1, 1):
        load_field(model.problem, state.u, state.s)
        model.problem.set_parameter("f", state.p)
        centres: list[float] = []
        solver = ConfirmedStability(model.problem, ps.STABILITY) if stability else None
        settings = replace(ps.CONTINUATION, direction=direction, max_steps=max_steps,
                           linear_solver=linear_solver or ps.CONTINUATION.linear_solver)
        try:
            branch = continuation(model.problem, "f", bounds, settings, events=[Fold()], stability=solver,
                                  on_point=lambda system, point, x: centres.append(centre(x.u)))
        except ConvergenceError as error:
            branch = getattr(error, "branch", None)
            if branch is None or not branch.points:
                raise
            log.warning("the centred cluster's branch (direction %+d) stopped: %s", direction, error)
        finally:
            if solver is not None:
                solver.destroy()
        rows = [{**row, "eps_centre": math.exp(c), "R_c": float(equimolar_radius(a, row["f"], row["f_gas"]))}
                for row, c in zip(ps.rows(branch), centres)]
        halves.append(rows[::-1] if direction < 0 else rows[1:])
        folds += [{"f": e.value, "p": e.record["functionals"]["p"]} for e in branch.events_of("fold")]
        iterations += sum(p.newton_iterations for p in branch.points)
        counts.update(branch.counts)
        timings.update({key: value for key, value in branch.seconds.items() if key != "total"})
    log.info("quarter-disk of diameter %g, %d cells, P%d (%d unknowns): centred clusters from f = %.6g to %.6g, %d folds",
             diameter, cells, degree, model.problem.size() + 1, min(r["f"] for r in halves[0]),
             max(r["f"] for r in halves[1]), len(folds))
    return RoundCluster(domain, {"f": f_guess, "radius": radius}, halves[0] + halves[1], folds,
                        time.perf_counter() - started, iterations, model.problem.size() + 1, dict(counts),
                        dict(timings))


def formed(rows: list[dict]) -> list[dict]:
    """The points whose densest point is the centre, packed (below 1e-6): a formed round cluster."""
    return [row for row in rows if row["eps_centre"] < 1e-6 and row["eps_centre"] <= (1 + 1e-9) * row["eps_min"]]


def fit_window(rows: list[dict], radius: float, xi: float, smallest: float = 0.0) -> list[dict]:
    """The formed clusters of radius at least `smallest` with room for the gas to reach its plateau
    before the wall: a gap radius - R_c of at least 5 gas decay lengths xi."""
    return [row for row in formed(rows) if radius - row["R_c"] >= 5 * xi and row["R_c"] >= smallest]


def curvature_fit(R_c, p, P_star: float, order: int = 2) -> dict:
    """Least squares P = P_inf + c_1/R_c (+ c_2/R_c^2): P_inf, the coefficients, and P_inf - P*.

    `P_inf_sampling_spread` is the larger change of P_inf when only every other point is fitted
    (the points in order of R_c, either half; None where a half has fewer than order + 2 points).
    Where the law is exact it is round-off. Where the pressures scatter about the law (a ripple
    as the front crosses the cells, noise), P_inf depends on where along R_c the branch happens
    to be sampled, and the spread is of the order of that error, which the residual does not
    give. A smooth term beyond the law moves both halves alike and is not in the spread: the
    windows' different lower ends (`fit_window`) show that one."""
    x = 1.0 / np.asarray(R_c, dtype=float)
    p = np.asarray(p, dtype=float)
    coefficients = np.polynomial.polynomial.polyfit(x, p, order)
    residual = p - np.polynomial.polynomial.polyval(x, coefficients)
    along = np.argsort(x, kind="stable")
    halves = [along[0::2], along[1::2]]
    spread = None
    if min(len(half) for half in halves) >= order + 2:
        spread = max(abs(float(np.polynomial.polynomial.polyfit(x[half], p[half], order)[0] - coefficients[0]))
                     for half in halves)
    return {"P_inf": float(coefficients[0]), "coefficients": [float(c) for c in coefficients[1:]],
            "P_inf_minus_P_star": float(coefficients[0] - P_star), "rms_residual": float(np.sqrt(np.mean(residual**2))),
            "points": int(len(x)), "P_inf_sampling_spread": spread}
