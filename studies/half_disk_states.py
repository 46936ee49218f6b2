"""Multi-cluster states of the half-disk, built on the quarter-disk and unfolded, and their stability.

fig3, Gamma = 0.9, f = 0.85, half-disk of diameter 40 (cell size 0.5, P1): the wall pair (the
quarter-disk's m = 2 branch, its cluster at the corner on the x-axis, mirrored: a cluster at each
end of the diameter), the centred cluster and the ring (the 1D front bent round on the
quarter-disk, dense inside or outside), each unfolded onto the half-disk (u interpolated at
(|x|, y), Newton at fixed f) and analysed there (`forms.half_disk_states`); and, as the check of a
known Morse index, 2 and 3 stripe fronts on the rectangle [0, 30 n] x [0, 6] (cell size 0.5),
mirrored from the one-front stripe dof for dof: n - 1 unstable eigenvalues.
Per state: the clusters (connected dense regions), n_unstable, marginal, the resolution floor, the
largest eigenvalues on the full domain and n_unstable on the reduced one, Newton's correction of
the unfolded guess, the time, and a short continuation in f (8 points towards larger f) on the
half-disk from the unfolded state with its unstable counts. Plot: 1/zeta of each state. `--quick`: the centred cluster and
the ring only (no continuation).
"""
from __future__ import annotations

import logging
import sys
import time

import numpy as np

from forms import half_disk_states as hd
from forms.parameters import preset
from studies._common import run_study

GAMMA, F = 0.9, 0.85
DIAMETER, CELLS = 40.0, 80
STRIPE = {"length": 30.0, "width": 6.0, "cells": 60}
CONTINUED = 8  # points of the short continuation on the half-disk from each unfolded state
log = logging.getLogger(__name__)


def _describe(state: hd.HalfDiskState) -> dict:
    x, u = hd.gathered_field(state.model, state.state.u)
    started = time.perf_counter()
    continued = [] if state.model.domain.shape != "half-disk" else hd.follow_on(state, max_steps=CONTINUED)
    continued_seconds = time.perf_counter() - started
    record = state.summary()
    stability = record["stability"]
    reduced = record.pop("reduced")
    row = {**{key: record[key] for key in ("kind", "f", "p", "clusters", "change", "unknowns", "seconds")},
           "domain": state.model.domain.shape, "length": state.model.domain.length,
           "n_unstable": stability["n_unstable"], "marginal": stability["marginal"], "floor": stability["floor"],
           "count": stability["count"], "eigenvalues": stability["eigenvalues_re"][:6],
           "reduced_n_unstable": None if reduced is None else reduced["n_unstable"],
           "reduced_eigenvalues": None if reduced is None else reduced["eigenvalues_re"][:3],
           "continued": [{key: point[key] for key in ("f", "p", "n_unstable", "marginal", "floor")} for point in continued],
           "continued_seconds": continued_seconds,
           "field": {"x": x[:, 0].round(6).tolist(), "y": x[:, 1].round(6).tolist(),
                     "n": (1.0 / (1.0 + np.exp(u))).round(8).tolist()}}
    log.info("%s (%s, %d unknowns): %d cluster(s), p = %.6f, %d unstable (reduced domain: %s), marginal %s, floor %.2e, "
             "largest eigenvalues %s; Newton moved the unfolded u by %.2e; %s", row["kind"], row["domain"],
             row["unknowns"], row["clusters"], row["p"], row["n_unstable"], row["reduced_n_unstable"], row["marginal"],
             row["floor"], ", ".join(f"{v:.4g}" for v in row["eigenvalues"][:4]), row["change"],
             ", ".join(f"{key} {value:.1f} s" for key, value in row["seconds"].items()))
    if continued:
        log.info("%s continued on the half-disk over f in [%.4f, %.4f] (%d points, %.1f s): n_unstable %s", row["kind"],
                 min(p["f"] for p in continued), max(p["f"] for p in continued), len(continued), continued_seconds,
                 sorted({p["n_unstable"] for p in continued}))
    return row


def compute(points: int) -> dict:
    params = preset("fig3")
    started = time.perf_counter()
    kinds = hd.KINDS if points > 2 else ("centre", "ring")
    states = hd.half_disk_states(params, DIAMETER, CELLS, F, GAMMA, kinds)
    if points > 2:
        states += hd.stripes(params, STRIPE["length"], STRIPE["width"], STRIPE["cells"], F, GAMMA, (2, 3))
    rows = [_describe(state) for state in states]
    for state in states:
        state.destroy()
    return {"gamma": GAMMA, "f": F, "diameter": DIAMETER, "cells": CELLS, "stripe": STRIPE, "states": rows,
            "seconds": time.perf_counter() - started}


def plot(data: dict):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    disks = [row for row in data["states"] if row["domain"] == "half-disk"]
    stripes = [row for row in data["states"] if row["domain"] == "rectangle"][-1:]
    figure = plt.figure(figsize=(4.2 * len(disks), 3.4 + 1.6 * len(stripes)))
    grid = figure.add_gridspec(1 + len(stripes), len(disks), height_ratios=[3.4] + [1.6] * len(stripes))
    axes = [figure.add_subplot(grid[0, i]) for i in range(len(disks))] + [figure.add_subplot(grid[1, :]) for _ in stripes]
    for ax, row in zip(axes, disks + stripes):
        field = row["field"]
        image = ax.tricontourf(field["x"], field["y"], field["n"], levels=np.linspace(0.6, 1.0, 21), extend="both")
        marginal = ", marginal" if row["marginal"] else ""
        ax.set_title(f"{row['kind']}: {row['clusters']} cluster(s)\n{row['n_unstable']} unstable{marginal}, "
                     f"largest lambda = {row['eigenvalues'][0]:.3g}", fontsize=9)
        ax.set_aspect("equal")
        ax.set(xlabel="x", ylabel="y")
    figure.colorbar(image, ax=axes, label="1/zeta", shrink=0.8)
    figure.suptitle(f"steady states at f = {data['f']:g}, Gamma = {data['gamma']:g}: the half-disk of diameter "
                    f"{data['diameter']:g} (unfolded from the quarter-disk) and stripe fronts (mirrored)", fontsize=10)
    return figure


def main(argv=None) -> dict:
    return run_study("half_disk_states", __doc__, compute, plot, quick_points=2, points=4, argv=argv)


if __name__ == "__main__":
    main(sys.argv[1:])
