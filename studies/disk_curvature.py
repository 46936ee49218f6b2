"""A round cluster in the centre of a disk: its pressure against 1/radius, extrapolated to the area rule.

fig3, Gamma = 0.9. On quarter-disks (the disk's states symmetric about two diameters) of diameters D,
the branch of centred round clusters is entered from a close-packed disk of radius a/2 in the
area rule's gas (Newton at fixed f) and continued in f both ways, through the critical nucleus's
fold to small clusters and up to f = 0.97 (`forms.round_cluster.centred_cluster`), with the
equimolar radius R_c at every point.
Points count for the fit where the cluster is formed (its centre the densest point, below 1e-6:
close-packed) and
the gas around it has room to reach its plateau (a gap a - R_c of at least 5 gas decay lengths
xi = 1/sqrt(Phi_zeta/F) at f_gas*, so that the wall does not squeeze it). There P is fitted by
P_inf + c_1/R_c + c_2/R_c^2 (`curvature_fit`) and P_inf compared with P* of the area rule, for
windows starting at R_c = 0 (every formed cluster), 20 and 30. Each fit also gives the change of
P_inf when only every other point is fitted (`P_inf_sampling_spread`): how much P_inf depends on
where the branch was sampled, for the scatter of the pressures about the law.
Cells of size 0.5 (2 per diameter), P1 and P2. JSON: per disk and degree the branch, the fit, its
time; plot: P against 1/R_c with the fits and P*, and P - P* against R_c on logarithmic axes.
"""
from __future__ import annotations

import logging
import sys

import numpy as np

from bifurcation.errors import ConvergenceError
from forms.area_rule import binodal
from forms.parameters import preset
from forms.round_cluster import centred_cluster, curvature_fit, fit_window, flat_front, formed
from forms.phase_separated import gas_decay_length
from studies._common import run_study

GAMMA = 0.9
CELLS_PER_DIAMETER = 2
log = logging.getLogger(__name__)


SMALLEST = (0.0, 20.0, 30.0)  # the fit windows' lower ends in R_c: the extrapolation's dependence on them


def compute(points: int) -> dict:
    params = preset("fig3")
    star = binodal(params, GAMMA)
    P_star, f_gas_star = float(star.P[0]), float(star.f_gas[0])
    xi = gas_decay_length(params, GAMMA)
    cases = [(80.0, 1), (80.0, 2), (120.0, 1), (160.0, 2)][:points]
    data = {"gamma": GAMMA, "P_star": P_star, "f_gas_star": f_gas_star, "gas_decay_length": xi, "cases": []}
    front = flat_front(params, GAMMA)
    for diameter, degree in cases:
        try:
            # the default linear solver, a fresh factorisation at every iterate: on OpenBLAS one costs
            # some 7 solves at 1e5 unknowns, too few for keeping it across iterates (reuse_factor) to
            # pay; the D = 160 P2 branch took 296 s so, 349 s reused (two runs side by side)
            cluster = centred_cluster(params, diameter, int(CELLS_PER_DIAMETER * diameter), degree, GAMMA,
                                      radius=0.5 * diameter / 2, front=front)
        except ConvergenceError as error:
            log.info("D = %g, P%d: %s", diameter, degree, error)
            data["cases"].append({"diameter": diameter, "degree": degree, "failed": str(error)})
            continue
        fits = []
        for smallest in SMALLEST:
            window = fit_window(cluster.rows, diameter / 2, xi, smallest)
            if len(window) < 6:
                continue
            R = [row["R_c"] for row in window]
            fit = curvature_fit(R, [row["p"] for row in window], P_star)
            fits.append({**fit, "R_range": [min(R), max(R)]})
            log.info("D = %g, P%d, R_c in [%.1f, %.1f] (%d points): P_inf - P* = %.3e (every other point: +- %.1e), "
                     "c_1 = %.4f", diameter, degree, min(R), max(R), len(R), fit["P_inf_minus_P_star"],
                     float("nan") if fit["P_inf_sampling_spread"] is None else fit["P_inf_sampling_spread"],
                     fit["coefficients"][0])
        log.info("D = %g, P%d, %d unknowns: %d points, %d Newton iterations, %d factorisations, %.1f s (%.2f s per "
                 "point)", diameter, degree, cluster.unknowns, len(cluster.rows), cluster.newton_iterations,
                 cluster.counts.get("factorisations", 0), cluster.seconds, cluster.seconds / len(cluster.rows))
        data["cases"].append({"diameter": diameter, "degree": degree, "cells": cluster.domain.cells,
                              "start": cluster.start, "folds": cluster.folds, "rows": cluster.rows, "fits": fits,
                              "seconds": cluster.seconds, "newton_iterations": cluster.newton_iterations,
                              "unknowns": cluster.unknowns, "seconds_per_point": cluster.seconds / len(cluster.rows),
                              "counts": cluster.counts, "timings": cluster.timings})
    return data


def plot(data: dict):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, (left, right) = plt.subplots(1, 2, figsize=(12, 4.6))
    P_star = data["P_star"]
    for i, case in enumerate(c for c in data["cases"] if "rows" in c):
        color = f"C{i}"
        label = f"D = {case['diameter']:g}, P{case['degree']}"
        rows = sorted(formed(case["rows"]), key=lambda row: row["R_c"])
        R = np.array([row["R_c"] for row in rows])
        p = np.array([row["p"] for row in rows])
        left.plot(1 / R, p, ".", color=color, ms=3, label=f"{label}: centred clusters")
        right.loglog(R, p - P_star, ".", color=color, ms=3, label=label)
        if case["fits"]:
            fit = case["fits"][0]
            lo, hi = fit["R_range"]
            x = np.linspace(0.0, 1 / lo, 100)
            left.plot(x, np.polynomial.polynomial.polyval(x, [fit["P_inf"], *fit["coefficients"]]), "-", color=color,
                      lw=1, label=f"fit on R_c in [{lo:.3g}, {hi:.3g}]: P_inf - P* = {fit['P_inf_minus_P_star']:.2e}")
    left.axhline(P_star, color="k", lw=0.8, ls=":", label=f"area rule P* = {P_star:.6g}")
    left.set(xlabel="1 / R_c (equimolar radius)", ylabel="p", title="centred round cluster: pressure against curvature",
             xlim=(0, None))
    right.set(xlabel="R_c", ylabel="p - P*", title="the excess over the area rule (points with p > P*)")
    for ax in (left, right):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    figure.tight_layout()
    return figure


def main(argv=None) -> dict:
    return run_study("disk_curvature", __doc__, compute, plot, quick_points=1, points=4, argv=argv)


if __name__ == "__main__":
    main(sys.argv[1:])
