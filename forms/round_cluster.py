"""A round cluster in the centre of a disk, and the curvature correction to the coexistence pressure.

On a disk of radius a the axisymmetric Neumann mode J_0(j'_{0,1} r/a) turns unstable at its own
branch point (after the m = 1 and m = 2 modes); one half of the bifurcating branch puts the dense
phase in the centre (a round cluster in a gas), the other at the wall (a gas bubble in a dense
ring). Both are symmetric about every diameter, so they are followed on the half-disk
(`forms.spatial.Domain`, shape "half-disk"), which also keeps the non-axisymmetric modes
cos(m theta) in the stability count.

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
from dataclasses import dataclass

import numpy as np

from bifurcation.continuation import ContinuationSettings, continuation
from bifurcation.eigen import StabilitySolver
from bifurcation.errors import ConvergenceError
from forms import phase_separated as ps
from forms.parameters import ModelParameters
from forms.spatial import Domain, finite_size_spinodal, spatial_model

__all__ = ["J0_PRIME_ZERO", "RoundCluster", "axisymmetric_branch_point", "centred_cluster", "equimolar_radius",
           "curvature_fit"]

log = logging.getLogger(__name__)

J0_PRIME_ZERO = 3.8317059702075125  # the first zero of J_0' (= J_1): the first axisymmetric Neumann mode


@dataclass
class RoundCluster:
    """The centred-cluster branch: per point f, p, f_gas, eps_min, eps at the centre, R_c."""

    domain: Domain
    branch_point: dict  # f, p, kind, f_analytic
    rows: list[dict]
    folds: list[dict]
    seconds: float
    newton_iterations: int


def equimolar_radius(radius: float, f, f_gas):
    """R_c = a sqrt((f - f_gas)/(1 - f_gas)): the radius of a close-packed disk that, with the gas
    at f_gas around it, gives the mean filling f."""
    f, f_gas = np.asarray(f, dtype=float), np.asarray(f_gas, dtype=float)
    return radius * np.sqrt(np.clip((f - f_gas) / (1.0 - f_gas), 0.0, None))


def axisymmetric_branch_point(model, params: ModelParameters, gamma: float):
    """The branch point of the first axisymmetric mode on the homogeneous branch of `model` (a disk
    or half-disk): the homogeneous branch continued with its stability over a window around the
    dispersion relation's prediction, narrower than the distance to the neighbouring modes'."""
    domain = model.domain
    a = domain.length / 2
    k0 = J0_PRIME_ZERO / a
    predicted = finite_size_spinodal(params, k0, gamma)
    others = [finite_size_spinodal(params, k, gamma) for k, _, label in domain.neumann_modes(12)
              if not label.startswith("m = 0, l = 1")]
    gap = min(abs(f - predicted) for f in others)
    half = min(0.4 * gap, 0.01)
    model.set_homogeneous(predicted - half, gamma)
    solver = StabilitySolver(model.problem, ps.STABILITY)
    try:
        branch = continuation(model.problem, "f", (predicted - half, predicted + half),
                              ContinuationSettings(step=half / 4, max_step=half / 4), stability=solver,
                              keep_event_states=True)
    finally:
        solver.destroy()
    if len(branch.branch_points) != 1:
        raise ConvergenceError(f"expected one branch point for f in [{predicted - half:.8g}, {predicted + half:.8g}] "
                               f"(the axisymmetric mode), found {len(branch.branch_points)}")
    return branch.branch_points[0], predicted


def _centre_value(model, u) -> float:
    """u at the dof nearest the disk's centre (global)."""
    V = model.problem.u.function_space
    n = V.dofmap.index_map.size_local
    x = V.tabulate_dof_coordinates()[:n, :2]
    values = u.getArray(readonly=True)[:n]
    distance = np.hypot(x[:, 0], x[:, 1]) if n else np.array([np.inf])
    i = int(np.argmin(distance))
    mine = (float(distance[i]), float(values[i]) if n else math.nan)
    return min(model.mesh.comm.allgather(mine))[1]


def centred_cluster(params: ModelParameters, diameter: float, cells: int, degree: int, gamma: float,
                    f_stop: float = 0.97, stability: bool = False) -> RoundCluster:
    """Switch at the axisymmetric branch point of the half-disk of this diameter and follow the half
    of the new branch whose dense phase is in the centre, in f up to f_stop."""
    import time

    started = time.perf_counter()
    domain = Domain(2, "half-disk", diameter, None, cells, degree)
    model = spatial_model(params, domain, 0.5, gamma)
    point, predicted = axisymmetric_branch_point(model, params, gamma)
    log.info("half-disk of diameter %g, %d cells, P%d (%d unknowns): axisymmetric branch point at f = %.10f "
             "(dispersion relation %.10f)", diameter, cells, degree, model.problem.size() + 1, point.value, predicted)
    chosen = None
    for sign in (1, -1):
        (branch,) = ps.follow(model, point, (0.5, f_stop), stability=stability, keep_states=True,
                              switch_settings=ps.SwitchSettings(amplitude=ps.SWITCH.amplitude, signs=(sign,)))
        if branch.branch.points and branch.switched.error is None:
            centres = [_centre_value(model, state.u) for state in branch.states]
            if centres[-1] < math.log(1.0 / branch.rows[-1]["f_gas"] - 1.0):  # denser in the centre than the gas
                chosen = branch
                break
        branch.destroy()
    if chosen is None:
        raise ConvergenceError(f"neither half of the axisymmetric branch at f = {point.value:.10g} was followed to a "
                               "centred cluster")
    a = diameter / 2
    rows = []
    for row, u_centre in zip(chosen.rows, centres):
        rows.append({**row, "eps_centre": math.exp(u_centre),
                     "R_c": float(equimolar_radius(a, row["f"], row["f_gas"]))})
    iterations = sum(p.newton_iterations for p in chosen.branch.points)
    chosen.destroy()
    record = {"f": point.value, "p": point.record["functionals"]["p"], "kind": point.kind, "f_analytic": predicted}
    point.destroy()
    return RoundCluster(domain, record, rows, chosen.folds, time.perf_counter() - started, iterations)


def curvature_fit(R_c, p, P_star: float, order: int = 2) -> dict:
    """Least squares P = P_inf + c_1/R_c (+ c_2/R_c^2): P_inf, the coefficients, and P_inf - P*."""
    x = 1.0 / np.asarray(R_c, dtype=float)
    coefficients = np.polynomial.polynomial.polyfit(x, np.asarray(p, dtype=float), order)
    residual = np.asarray(p) - np.polynomial.polynomial.polyval(x, coefficients)
    return {"P_inf": float(coefficients[0]), "coefficients": [float(c) for c in coefficients[1:]],
            "P_inf_minus_P_star": float(coefficients[0] - P_star), "rms_residual": float(np.sqrt(np.mean(residual**2))),
            "points": int(len(x))}
