"""Coarsening of two-front states: the rate of their one unstable mode against front-interaction
theory.

Question. A box of width L with no-flux walls at filling f inside the binodal holds a steady
state with one front (a cluster at one wall), which is stable, and steady states with more
fronts, which are not. Two fronts can sit in two ways: a cluster in the centre with gas at both
walls, or a cluster at each wall with the gas between. Either has one unstable mode (Morse index
1) that ends in the one-front state: the centred cluster slides to a wall; the two wall clusters
exchange mass until one is gone. How fast? The mode's rate lambda is the state's inverse lifetime.

Theory. For the mass-conserving Allen-Cahn equation (Carr & Pego 1989 without the constraint;
Ward, Bates & Xun with it) fronts interact through the layer between them with a strength
exp(-l/xi): l the layer's width, xi the length over which that phase's plateau relaxes, and a
front next to a no-flux wall interacts with its mirror image, 2 x (its distance to the wall)
away. The mass constraint fixes the total width of each phase, so the one free coordinate is a
slide s of the pattern, and its energy is -A [exp(-(l + 2s)/xi) + exp(-(l - 2s)/xi)] with l the
front-image distance through the phase at the walls: a maximum, lambda ~ C exp(-l/xi).

* Centred cluster: the phase at the walls is the gas, and the front-image distance across
  either wall is the gas's whole width d (two wall layers of d/2). So lambda ~ exp(-d/xi) with
  xi = `forms.phase_separated.gas_decay_length` = sqrt(F/Phi_zeta) at the area rule's gas
  (3.0595 diameters at Gamma = 0.9, preset fig3). This is the law tested here.
* Clusters at both walls: the slide is the gas layer's, d is fixed by the mass, and the
  front-image distance goes through the cluster (its total width w = L - d). The cluster sits
  at close packing, where F diverges and Phi vanishes; the area rule gives no decay length for
  it, and its rate is measured here (fitted against w and d), not predicted. Its core has no
  plateau either: eps = zeta - 1 falls exponentially towards the wall, and the rate is compared
  with eps there (eps_min, the ln-ln slope): a rate proportional to the core's density deficit.

Method. For each L the two-front state is `forms.reflection.two_front_state` (the stable
one-cluster state of [0, L/2], mirrored about L/2 and corrected by Newton on [0, L]). Its
one-cluster state has the cluster at x = L/2, so the unflipped mirror is the centred cluster and
`flip=True` gives the clusters at the walls (`gas_layer` reads which from the profile). The
spectrum is `bifurcation.eigen.StabilitySolver` with the thermal mass (the model's time unit)
and `forms.phase_separated.STABILITY`'s settings; lambda, the largest eigenvalue, counts only
above its resolution floor (`Stability.floor`, below which its sign is not resolved).

Gas layer width. d is measured on the profile: the local filling 1/zeta crosses the midpoint of
the gas plateau (1/(1 + eps_max)) and the cluster's densest value (1/(1 + eps_min)) at two
points (linear interpolation between dofs), the fronts; d is the gas's share of [0, L] between
them. Why the profile and not the lever rule: the law is about where the fronts are, while the
lever rule L (f_c - f)/(f_c - f_gas) assumes sharp fronts at plateau densities and so misses
them by a front-shape term. A constant offset in d changes C, not the slope, so both are fitted:
the lever rule's width also drifts a little with L (f_gas approaches the area rule's as the gas
grows), which shows as a 1% shorter xi.

Mesh check. Every lambda is at 4 cells per diameter (P1, `cluster_state`'s element), and every
centred state is also solved at 8 and 16: the relative change 4 -> 8 estimates the discretisation
error, and the ratio of successive changes gives the observed order (P1: 2).

Fit. ln lambda = a - d/xi_fit by least squares; xi_fit against gas_decay_length. The prefactor C
varies slowly with d, which a global fit folds into the slope; the local decay lengths between
consecutive boxes (at 16 cells per diameter) are free of it and show the approach to xi.

`python -m studies.coarsening --out DIR` writes coarsening.json and coarsening.png; with CI set
(or --quick) three boxes instead of seven.
"""
from __future__ import annotations

import math
import time

import numpy as np

from bifurcation.eigen import StabilitySolver
from forms import phase_separated as ps
from forms.parameters import preset
from forms.reflection import two_front_state
from studies._common import run_study

GAMMA, FILLING = 0.9, 0.8
LENGTHS = (40.0, 50.0, 60.0, 70.0, 80.0, 90.0, 100.0)
QUICK_LENGTHS = (40.0, 60.0, 80.0)


def local_filling(model, u) -> tuple[np.ndarray, np.ndarray]:
    """(x, 1/zeta) at every dof, sorted by x (every rank)."""
    xs, us = ps.gathered_profile(model, u)
    eps = np.exp(us) if model.unknown == "log" else us - 1.0
    return xs, 1.0 / (1.0 + eps)


def crossings(x: np.ndarray, y: np.ndarray, level: float) -> np.ndarray:
    """The points where the piecewise-linear y(x) crosses `level`, in order."""
    above = y > level
    where = np.flatnonzero(above[1:] != above[:-1])
    return x[where] + (level - y[where]) * (x[where + 1] - x[where]) / (y[where + 1] - y[where])


def gas_layer(model, state, length: float) -> dict:
    """The gas layer of a loaded two-front state: its width by the profile (the two fronts'
    mid-value crossings) and by the lever rule, and the plateau densities used."""
    coexistence = ps.coexistence(model)
    f_gas, f_cluster = coexistence["f_gas"], 1.0 / (1.0 + coexistence["eps_min"])
    x, filling = local_filling(model, state.u)
    fronts = crossings(x, filling, 0.5 * (f_gas + f_cluster))
    if len(fronts) != 2:
        raise ValueError(f"a two-front state at L = {length} crosses the mid value {len(fronts)} times")
    # gas at the walls: the two wall layers add up to the gas width, which is also the distance
    # from either front to its image across its wall
    gas_at_walls = bool(filling[0] < 0.5 * (f_gas + f_cluster))
    inner = float(fronts[1] - fronts[0])
    return {"gas_at_walls": gas_at_walls, "f_gas": f_gas, "f_cluster": f_cluster, "eps_min": coexistence["eps_min"],
            "fronts": fronts.tolist(),
            "d": length - inner if gas_at_walls else inner, "cluster_width": inner if gas_at_walls else length - inner,
            "d_lever": length * (f_cluster - FILLING) / (f_cluster - f_gas)}


def analysed(params, length: float, cells_per_diameter: int = 4, flip: bool = False) -> dict:
    """The two-front state at (FILLING, GAMMA) on [0, length]: its gas layer, its leading
    eigenvalue (thermal mass) with floor, count and marginal flag, and the seconds taken."""
    started = time.perf_counter()
    model, state = two_front_state(params, length, FILLING, GAMMA, cells_per_diameter, flip)
    solver = StabilitySolver(model.problem, ps.STABILITY)
    try:
        stability = solver.compute()
        layer = gas_layer(model, state, length)
    finally:
        solver.destroy()
        state.destroy()
    rate = float(stability.eigenvalues[0].real)
    return {"L": length, "cells_per_diameter": cells_per_diameter, "flip": flip, **layer, "lambda": rate,
            "lambda_next": float(stability.eigenvalues[1].real), "floor": stability.floor,
            "n_unstable": stability.n_unstable, "marginal": stability.marginal,
            "lifetime": 1.0 / rate if rate > 0 else math.inf, "seconds": time.perf_counter() - started}


def fitted(rows: list[dict], width: str = "d", rate: str = "lambda") -> dict:
    """ln lambda = a - d/xi_fit over rows by least squares (the rows' `width` and `rate` keys):
    returns xi_fit, a, the largest residual and the e-folds of lambda spanned."""
    d = np.array([row[width] for row in rows])
    log_rate = np.log([row[rate] for row in rows])
    slope, intercept = np.polyfit(d, log_rate, 1)
    residual = log_rate - (intercept + slope * d)
    return {"xi_fit": -1.0 / slope, "a": intercept, "max_residual": float(np.max(np.abs(residual))),
            "e_folds": float(log_rate.max() - log_rate.min())}


def refined(params, row: dict) -> dict:
    """The row's lambda at 8 and 16 cells per diameter too: the relative change 4 -> 8 and the
    observed order of convergence, log2 of the ratio of successive changes (P1: 2 expected)."""
    fine, finer = (analysed(params, row["L"], cells, row["flip"])["lambda"] for cells in (8, 16))
    changes = abs(fine - row["lambda"]), abs(finer - fine)
    return {"lambda_8": fine, "lambda_16": finer, "refinement_change": changes[0] / abs(fine),
            "observed_order": math.log2(changes[0] / changes[1]) if changes[1] > 0 else math.inf}


def local_decay_lengths(rows: list[dict], width: str = "d", rate: str = "lambda") -> list[float]:
    """-(d_{i+1} - d_i)/(ln lambda_{i+1} - ln lambda_i) between consecutive rows: the decay length
    free of a prefactor that varies slowly with d."""
    d = np.array([row[width] for row in rows])
    return (-np.diff(d) / np.diff(np.log([row[rate] for row in rows]))).tolist()


def compute(points: int = len(LENGTHS)) -> dict:
    params = preset("fig3")
    lengths = LENGTHS if points == len(LENGTHS) else QUICK_LENGTHS
    # flip=False: `two_front_state`'s one-cluster state has its cluster at the half box's far end,
    # so the unflipped mirror is the centred cluster with gas at both walls (checked by gas_layer)
    rows = [analysed(params, length) for length in lengths]
    for row in rows:
        row.update(refined(params, row))
    walls = [analysed(params, length, flip=True) for length in lengths]
    return {"preset": "fig3", "gamma": GAMMA, "f": FILLING, "xi_gas": ps.gas_decay_length(params, GAMMA),
            "rows": rows, "fit": fitted(rows), "fit_16": fitted(rows, rate="lambda_16"), "fit_lever": fitted(rows, "d_lever"),
            "local_xi": local_decay_lengths(rows, rate="lambda_16"),
            "clusters_at_walls": walls, "fit_clusters_at_walls": fitted(walls),
            "fit_clusters_at_walls_width": fitted(walls, "cluster_width"),
            "local_xi_clusters_at_walls_width": local_decay_lengths(walls, "cluster_width"),
            # the wall clusters' rate against their core's density at the wall (ln-ln slope)
            "rate_against_eps_min_clusters_at_walls": float(np.polyfit(np.log([row["eps_min"] for row in walls]),
                                                                       np.log([row["lambda"] for row in walls]), 1)[0])}


def plot(data: dict):
    from matplotlib.figure import Figure

    figure = Figure(figsize=(6.4, 4.4), layout="constrained")
    axes = figure.subplots()
    d = np.array([row["d"] for row in data["rows"]])
    log_rate = np.log([row["lambda"] for row in data["rows"]])
    fit, xi = data["fit"], data["xi_gas"]
    axes.plot(d, log_rate, "C0o", label="centred cluster, gas at walls, P1, 4 cells/diameter")
    fine = [row for row in data["rows"] if "lambda_16" in row]
    axes.plot([row["d"] for row in fine], np.log([row["lambda_16"] for row in fine]), "C0x",
              label="16 cells/diameter")
    walls = data["clusters_at_walls"]
    axes.plot([row["d"] for row in walls], np.log([row["lambda"] for row in walls]), "C3s", mfc="none",
              label=f"clusters at both walls (slope -1/{data['fit_clusters_at_walls']['xi_fit']:.3f})")
    axes.plot(d, fit["a"] - d / fit["xi_fit"], "C0-", label=f"fit: slope -1/{fit['xi_fit']:.3f}")
    # the theory's slope, through the fit's mean point (the prefactor is not predicted here)
    anchor = np.mean(log_rate) + np.mean(d) / xi
    axes.plot(d, anchor - d / xi, "k--", label=f"theory: slope -1/xi, xi = {xi:.4f}")
    axes.set_xlabel("gas layer width d (diameters)")
    axes.set_ylabel("ln lambda (thermal time unit)")
    axes.set_title(f"Two-front states, f = {data['f']}, Gamma = {data['gamma']}")
    axes.legend()
    return figure


def main(argv=None) -> dict:
    return run_study("coarsening", __doc__, compute, plot, quick_points=len(QUICK_LENGTHS), points=len(LENGTHS),
                     argv=argv)


if __name__ == "__main__":
    main()
