"""The PDE's phase-separated states against the area rule: P and the gas plateau at f = 0.8.

For each R (0.0885 and 0), Gamma (0.9 and 0.8; fig3 preset) and domain length L, the stable
one-cluster state at f = 0.8 comes from the first branch point of the 1D homogeneous branch on a
P1 mesh of 4 cells per diameter (`forms.phase_separated.cluster_state`), and is carried to finer
meshes and to P2 (`forms.phase_separated.transfer`), where Newton at fixed f converges it.
Against `forms.area_rule.binodal` (P*, f_gas*): the error per mesh and degree with the wall time
of that Newton solve (a work-precision plot, one line per degree and case, at the largest L),
the observed orders from successive differences, and the error against L on the finest P2 mesh.
On short intervals that error is the gas's: the stretch between the front and the wall,
D = L (1 - f)/(1 - f_gas*) long, has not relaxed to its plateau, and f_gas - f_gas* falls like
exp(-D/ell), ell = sqrt(F/Phi_zeta) at the area rule's gas (`ps.gas_decay_length`); the plot
draws that rate (its prefactor fitted at the shortest L) and the data record the measured one.
A (case, L) whose branch cannot be followed is recorded with the error message.
"""
from __future__ import annotations

import logging
import sys
import time

import numpy as np

from bifurcation.errors import ConvergenceError
from forms import phase_separated as ps
from forms.area_rule import binodal
from forms.parameters import preset
from forms.spatial import Domain, spatial_model
from studies._common import run_study

GAMMA, FILLING = 0.9, 0.8
CASES = ((0.0885, 0.9), (0.0, 0.9), (0.0885, 0.8), (0.0, 0.8))  # (R, Gamma)
LENGTHS = (30.0, 40.0, 50.0, 60.0, 100.0, 200.0, 400.0, 800.0)
MESHES = {1: (4, 8, 16, 32), 2: (2, 4, 8, 16)}  # cells per diameter, per degree
log = logging.getLogger(__name__)


def one_length(params, length: float, gamma: float = GAMMA) -> dict:
    star = binodal(params, gamma)
    started = time.perf_counter()
    coarse, branch, state = ps.cluster_state(params, length, FILLING, gamma)
    branch_seconds = time.perf_counter() - started
    rows = []
    for degree, meshes in MESHES.items():
        for per_diameter in meshes:
            fine = spatial_model(params, Domain(1, "interval", length, None, int(per_diameter * length), degree),
                                 FILLING, gamma)
            clock = time.perf_counter()
            ps.solve_at(fine, ps.transfer(coarse, state, fine), FILLING)
            seconds = time.perf_counter() - clock
            c = ps.coexistence(fine)
            rows.append({"degree": degree, "cells_per_diameter": per_diameter, "dofs": fine.problem.size(),
                         "p": c["p"], "f_gas": c["f_gas"], "eps_min": c["eps_min"],
                         "p_error": c["p"] - float(star.P[0]), "f_gas_error": c["f_gas"] - float(star.f_gas[0]),
                         "seconds": seconds})
            log.info("R = %g, Gamma = %g, L = %g, P%d, %d cells/d: P - P* = %.3e, f_gas error = %.3e (%.3f s)",
                     params.R, gamma, length, degree, per_diameter, rows[-1]["p_error"], rows[-1]["f_gas_error"],
                     seconds)
    for degree in MESHES:
        mine = [row for row in rows if row["degree"] == degree]
        for quantity in ("p", "f_gas"):
            values = np.array([row[quantity] for row in mine])
            differences = np.abs(np.diff(values))
            orders = np.log2(differences[:-1] / differences[1:])
            for row, order in zip(mine[2:], orders):
                row[f"{quantity}_order"] = float(order)
    return {"length": length, "fold": branch.folds[0]["f"] if branch.folds else None, "branch_seconds": branch_seconds,
            "branch_points": len(branch.rows), "switch_amplitude": branch.switched.amplitude, "rows": rows}


def _finest(entry: dict) -> dict:
    return max((row for row in entry["rows"] if row["degree"] == 2), key=lambda row: row["dofs"])


def _second_finest(entry: dict) -> dict:
    return sorted((row for row in entry["rows"] if row["degree"] == 2), key=lambda row: row["dofs"])[-2]


def compute(points: int) -> dict:
    data = {"f": FILLING, "cases": []}
    for R, gamma in CASES:
        params = preset("fig3", R=R)
        star = binodal(params, gamma)
        ell = ps.gas_decay_length(params, gamma)
        case = {"R": R, "gamma": gamma, "P_star": float(star.P[0]), "f_gas_star": float(star.f_gas[0]),
                "gas_decay_length": ell, "decay_rate": (1 - FILLING) / ((1 - float(star.f_gas[0])) * ell),
                "lengths": []}
        for length in LENGTHS[:points]:
            try:
                case["lengths"].append(one_length(params, length, gamma))
            except ConvergenceError as error:
                log.info("R = %g, Gamma = %g, L = %g: %s", R, gamma, length, error)
                case["lengths"].append({"length": length, "failed": str(error)})
        done = [entry for entry in case["lengths"] if "rows" in entry]
        for before, after in zip(done, done[1:]):
            errors = [abs(_finest(entry)["f_gas_error"]) for entry in (before, after)]
            # a rate only while the finite-size error stands well above the mesh's (the change
            # from the second-finest P2 mesh)
            mesh = max(abs(_finest(entry)["f_gas"] - _second_finest(entry)["f_gas"]) for entry in (before, after))
            if min(errors) > 100 * mesh:
                after["measured_decay_rate"] = float(np.log(errors[0] / errors[1]) / (after["length"] - before["length"]))
        log.info("R = %g, Gamma = %g: decay length %.4f, predicted rate %.5f, measured %s", R, gamma, ell,
                 case["decay_rate"], [round(entry["measured_decay_rate"], 5) for entry in done if "measured_decay_rate" in entry])
        data["cases"].append(case)
    return data


def plot(data: dict):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, 3, figsize=(16, 5))
    for case, colour in zip(data["cases"], ("C0", "C1", "C2", "C3")):
        done = [entry for entry in case["lengths"] if "rows" in entry]
        if not done:
            continue
        name = f"R = {case['R']}, $\\Gamma$ = {case['gamma']}"
        widest = max(done, key=lambda entry: entry["length"])
        for degree, marker, style in ((1, "o", "-"), (2, "s", "--")):
            rows = [row for row in widest["rows"] if row["degree"] == degree]
            for ax, key in ((axes[0], "p_error"), (axes[1], "f_gas_error")):
                ax.loglog([row["seconds"] for row in rows], [max(abs(row[key]), 1e-16) for row in rows], style,
                          color=colour, marker=marker, label=f"P{degree}, {name}, L = {widest['length']:g}")
        lengths = np.array([entry["length"] for entry in done])
        finest = [_finest(entry) for entry in done]
        axes[2].semilogy(lengths, [max(abs(row["p_error"]), 1e-16) for row in finest], ":", color=colour, marker="o",
                         label=f"|P - P*|, {name}")
        f_gas = np.array([max(abs(row["f_gas_error"]), 1e-16) for row in finest])
        axes[2].semilogy(lengths, f_gas, "-", color=colour, marker="^", label=f"|f_gas - f_gas*|, {name}")
        predicted = f_gas[0] * np.exp(-case["decay_rate"] * (lengths - lengths[0]))
        shown = predicted > 1e-14
        axes[2].semilogy(lengths[shown], predicted[shown], "--", color=colour, alpha=0.5, lw=1)
    axes[0].set(xlabel="Newton solve at f = 0.8 [s]", ylabel="|P - P*|", title="work-precision: pressure (largest L)")
    axes[1].set(xlabel="Newton solve at f = 0.8 [s]", ylabel="|f_gas - f_gas*|",
                title="work-precision: gas plateau (largest L)")
    # a log L axis spreads the decades of L; the exponential's rate shows in the dashed lines
    axes[2].set(xscale="log", xlabel="L [diameters]", ylabel="error (finest P2)",
                title="error against L (dashed: exp(-L (1 - f)/((1 - f_gas*) ell)))")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=6)
    figure.tight_layout()
    return figure


def main(argv=None) -> dict:
    return run_study("pde_vs_area_rule", __doc__, compute, plot, quick_points=6, points=len(LENGTHS), argv=argv)


if __name__ == "__main__":
    main(sys.argv[1:])
