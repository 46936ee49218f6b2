"""The PDE's phase-separated states against the area rule: P and the gas plateau at f = 0.8.

For each R (0.0885 and 0), Gamma = 0.9 (fig3) and domain length L, the 1D homogeneous branch
is continued to its first branch point on a P1 mesh of 4 cells per diameter, the switched
branch followed through its fold to the stable cluster-plus-gas state at f = 0.8, and that state
carried to finer meshes and to P2 (`forms.phase_separated.transfer`), where Newton at fixed f
converges it. Against `forms.area_rule.binodal` (P*, f_gas): the error per mesh and degree with
the wall time of that Newton solve (a work-precision plot, one line per degree), the observed
orders from successive differences, and the error against L on the finest P2 mesh (the finite
size effect). A (R, L) whose branch cannot be followed is recorded with the error message.
"""
from __future__ import annotations

import logging
import sys
import time

import numpy as np

from bifurcation.errors import ConvergenceError
from bifurcation.eigen import StabilitySolver
from bifurcation.switching import SwitchSettings
from forms import phase_separated as ps
from forms.area_rule import binodal
from forms.parameters import preset
from forms.spatial import Domain, spatial_model
from studies._common import run_study

GAMMA, FILLING = 0.9, 0.8
LENGTHS = (50.0, 100.0, 200.0, 400.0)
MESHES = {1: (4, 8, 16, 32), 2: (2, 4, 8, 16)}  # cells per diameter, per degree
log = logging.getLogger(__name__)


def one_length(params, length: float) -> dict:
    star = binodal(params, GAMMA)
    started = time.perf_counter()
    coarse = spatial_model(params, Domain(1, "interval", length, None, int(4 * length), 1), FILLING - 0.01, GAMMA)
    stability = StabilitySolver(coarse.problem, ps.STABILITY)
    try:
        _, point = ps.first_branch_point(coarse, (FILLING - 0.01, 0.83), stability)
    finally:
        stability.destroy()
    (branch,) = ps.follow(coarse, point, (0.5, 0.85), stability=False, keep_states=True,
                          switch_settings=SwitchSettings(amplitude=0.025, signs=(1,)))
    state = ps.state_at(coarse, branch, FILLING)
    branch_seconds = time.perf_counter() - started
    rows = []
    for degree, meshes in MESHES.items():
        for per_diameter in meshes:
            fine = spatial_model(params, Domain(1, "interval", length, None, int(per_diameter * length), degree),
                                 FILLING, GAMMA)
            clock = time.perf_counter()
            ps.solve_at(fine, ps.transfer(coarse, state, fine), FILLING)
            seconds = time.perf_counter() - clock
            c = ps.coexistence(fine)
            rows.append({"degree": degree, "cells_per_diameter": per_diameter, "dofs": fine.problem.size(),
                         "p": c["p"], "f_gas": c["f_gas"], "eps_min": c["eps_min"],
                         "p_error": c["p"] - float(star.P[0]), "f_gas_error": c["f_gas"] - float(star.f_gas[0]),
                         "seconds": seconds})
            log.info("R = %g, L = %g, P%d, %d cells/d: P - P* = %.3e, f_gas error = %.3e (%.3f s)", params.R, length,
                     degree, per_diameter, rows[-1]["p_error"], rows[-1]["f_gas_error"], seconds)
    for degree in MESHES:
        mine = [row for row in rows if row["degree"] == degree]
        for quantity in ("p", "f_gas"):
            values = np.array([row[quantity] for row in mine])
            differences = np.abs(np.diff(values))
            orders = np.log2(differences[:-1] / differences[1:])
            for row, order in zip(mine[2:], orders):
                row[f"{quantity}_order"] = float(order)
    return {"length": length, "branch_point": point.value, "fold": branch.folds[0]["f"] if branch.folds else None,
            "branch_seconds": branch_seconds, "branch_points": len(branch.rows), "rows": rows}


def compute(points: int) -> dict:
    data = {"gamma": GAMMA, "f": FILLING, "cases": []}
    for R in (0.0885, 0.0):
        params = preset("fig3", R=R)
        star = binodal(params, GAMMA)
        case = {"R": R, "P_star": float(star.P[0]), "f_gas_star": float(star.f_gas[0]), "lengths": []}
        for length in LENGTHS[:points]:
            try:
                case["lengths"].append(one_length(params, length))
            except ConvergenceError as error:
                log.info("R = %g, L = %g: %s", R, length, error)
                case["lengths"].append({"length": length, "failed": str(error)})
        data["cases"].append(case)
    return data


def plot(data: dict):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    for case, style in zip(data["cases"], ("-", "--")):
        done = [entry for entry in case["lengths"] if "rows" in entry]
        if not done:
            continue
        widest = max(done, key=lambda entry: entry["length"])
        for degree, marker in ((1, "o"), (2, "s")):
            rows = [row for row in widest["rows"] if row["degree"] == degree]
            for ax, key in ((axes[0], "p_error"), (axes[1], "f_gas_error")):
                ax.loglog([row["seconds"] for row in rows], [max(abs(row[key]), 1e-16) for row in rows], style,
                          marker=marker, label=f"P{degree}, R = {case['R']}, L = {widest['length']:g}")
        finest = [min((row for row in entry["rows"] if row["degree"] == 2), key=lambda row: -row["dofs"]) for entry in done]
        lengths = [entry["length"] for entry in done]
        axes[2].semilogy(lengths, [max(abs(row["p_error"]), 1e-16) for row in finest], style, marker="o",
                         label=f"|P - P*|, R = {case['R']}")
        axes[2].semilogy(lengths, [max(abs(row["f_gas_error"]), 1e-16) for row in finest], style, marker="^",
                         label=f"|f_gas - f_gas*|, R = {case['R']}")
    axes[0].set(xlabel="Newton solve at f = 0.8 [s]", ylabel="|P - P*|", title="work-precision: pressure")
    axes[1].set(xlabel="Newton solve at f = 0.8 [s]", ylabel="|f_gas - f_gas*|", title="work-precision: gas plateau")
    axes[2].set(xlabel="L [diameters]", ylabel="error (finest P2)", title="error against L")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    figure.tight_layout()
    return figure


def main(argv=None) -> dict:
    return run_study("pde_vs_area_rule", __doc__, compute, plot, quick_points=3, points=len(LENGTHS), argv=argv)


if __name__ == "__main__":
    main(sys.argv[1:])
