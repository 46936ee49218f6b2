"""The 1D bifurcation diagram: the homogeneous branch and the phase-separated branches from its first branch point.

fig3, Gamma = 0.9, L = 100, 400 P1 cells: the homogeneous branch from f = 0.5 to 0.95 with its
branch points, then both switched branches of the first one (the cluster at either wall) to
f = 0.97 with the stability count at every point (`forms.branches.branches`, the library call
behind `granular-bif branches`). JSON: per branch the points (f, p, eps_min, f_gas, n_unstable),
the switch (amplitude, departure, the direction it leaves in), folds and changes of the unstable
count. Plot: p against f, stable
solid and unstable dashed, folds and branch points marked, the area rule's P* as reference;
and eps_min against f (the cluster's core approaching close packing).
"""
from __future__ import annotations

import sys

import numpy as np

from forms.branches import BranchesSettings, branches
from forms.parameters import preset
from forms.spatial import Domain
from studies._common import run_study

GAMMA = 0.9


def compute(points: int) -> dict:
    result = branches(preset("fig3", gamma=GAMMA), Domain(1, "interval", 100.0, None, points, 1),
                      BranchesSettings(f_start=0.5, f_stop=0.95, switch_stop=0.97))
    # the homogeneous state is uniform: its gas plateau 1/(1 + eps_max) is f itself
    rows = [{"f": p.f, "p": p.p, "eps_min": p.observables["eps_min"], "f_gas": 1.0 / (1.0 + p.observables["eps_max"]),
             "n_unstable": p.n_unstable} for p in result.homogeneous]
    keys = ("f", "p", "eps_min", "f_gas", "n_unstable")
    switched = []
    for b in result.followed:
        record = {key: value for key, value in b.record.items() if key not in keys}
        record["points"] = [dict(zip(keys, values)) for values in zip(*(b.record[key] for key in keys))]
        switched.append(record)
    return {"gamma": GAMMA, "length": 100.0, "cells": points, "P_star": result.binodal["P"],
            "f_gas_star": result.binodal["f_gas"],
            "homogeneous": {"points": rows,
                            "branch_points": [{"f": bp.f, "p": bp.p, "kind": bp.kind, "multiplicity": bp.multiplicity}
                                              for bp in result.branch_points]},
            "switched": switched}


def _stability_lines(ax, rows, color, label):
    f = np.array([row["f"] for row in rows])
    p = np.array([row["p"] for row in rows])
    stable = np.array([row["n_unstable"] == 0 for row in rows])
    for mask, style in ((stable, "-"), (~stable, "--")):
        ax.plot(np.where(mask, f, np.nan), np.where(mask, p, np.nan), style, color=color,
                label=f"{label} ({'stable' if style == '-' else 'unstable'})")


def plot(data: dict):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, (left, right) = plt.subplots(1, 2, figsize=(12, 4.5))
    _stability_lines(left, data["homogeneous"]["points"], "k", "homogeneous")
    bps = data["homogeneous"]["branch_points"]
    left.plot([bp["f"] for bp in bps], [bp["p"] for bp in bps], "o", color="k", ms=3, label="branch points")
    for branch, color in zip(data["switched"], ("tab:blue", "tab:orange")):
        label = f"switched, sign {branch['sign']:+d}"
        _stability_lines(left, branch["points"], color, label)
        left.plot([fold["f"] for fold in branch["folds"]], [fold["p"] for fold in branch["folds"]], "s", color=color)
        right.semilogy([row["f"] for row in branch["points"]], [row["eps_min"] for row in branch["points"]], color=color,
                       label=label)
    left.axhline(data["P_star"], color="gray", lw=0.8, label="area rule P*")
    left.set(xlabel="f", ylabel="p", title=f"1D, L = {data['length']:g}, Gamma = {data['gamma']}")
    right.set(xlabel="f", ylabel="eps_min = zeta_min - 1", title="the cluster's core")
    left.legend(fontsize=7)
    right.legend(fontsize=7)
    figure.tight_layout()
    return figure


def main(argv=None) -> dict:
    return run_study("switched_branches", __doc__, compute, plot, quick_points=200, points=400, argv=argv)


if __name__ == "__main__":
    main(sys.argv[1:])
