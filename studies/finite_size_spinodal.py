"""The finite-size spinodal: where a uniform gas in a box of width L first becomes unstable.

In an infinite system the homogeneous gas turns unstable at the bulk spinodal, dp/df = 0 (the
maximum of p in Fig. 2): there dPhi/dzeta at fixed pressure changes sign. In a box of width L
with no-flux walls heat conduction stabilises every mode but the longest, cos(pi x/L), which
turns unstable where

    F k^2 + dPhi/dzeta|_P = 0,   k = pi/L,

beyond the bulk spinodal. Near it dPhi/dzeta is linear in f - f_s, so the shift of the first
branch point is proportional to k^2:

    f_1(L) - f_s ~ C L^(-2).

The study computes f_1(L) twice and independently:

* by the PDE: the homogeneous branch of the spatial problem (P2 elements, 4 cells per particle
  diameter) continued in f with the SLEPc stability analysis at every point, the first branch
  point located where the first eigenvalue crosses zero;
* by the dispersion relation of the 0D closures (no mesh), a root in f;

and fits the exponent of the approach to the bulk spinodal. Fig3 preset, Gamma = 0.9.
"""
from __future__ import annotations

import math
import time

import numpy as np

from bifurcation.continuation import ContinuationSettings, continuation
from bifurcation.eigen import StabilitySolver
from forms.homogeneous import spinodal
from forms.parameters import preset
from forms.spatial import Domain, finite_size_spinodal, spatial_model
from studies._common import run_study

GAMMA = 0.9


def first_branch_point(params, length: float, cells_per_diameter: int = 4, degree: int = 2) -> dict:
    """The first branch point of the spatial homogeneous branch in an interval of `length`."""
    analytic = finite_size_spinodal(params, math.pi / length)
    # start just below the analytic value: the branch below it is stable and the point is known to be there
    window = 0.25 * (analytic - float(spinodal(params).f[0])) + 1e-4
    domain = Domain(1, "interval", length, None, int(cells_per_diameter * length), degree)
    started = time.perf_counter()
    model = spatial_model(params, domain, analytic - window)
    solver = StabilitySolver(model.problem)
    branch = continuation(model.problem, "f", (analytic - window, analytic + window),
                          ContinuationSettings(step=window / 3, max_step=window / 3), stability=solver)
    solver.destroy()
    first = branch.branch_points[0]
    return {"L": length, "f_pde": first.value, "f_dispersion": analytic, "error_estimate": first.record["parameter_error"],
            "kind": first.kind, "multiplicity": first.multiplicity, "p": first.record["functionals"]["p"],
            "seconds": time.perf_counter() - started}


def compute(points: int = 8) -> dict:
    params = preset("fig3", gamma=GAMMA)
    bulk = float(spinodal(params).f[0])
    lengths = np.geomspace(25.0, 25.0 * 2 ** (points - 1), points)
    rows = [first_branch_point(params, L) for L in lengths]
    shift = np.array([row["f_pde"] - bulk for row in rows])
    # the exponent from the two largest L (the L^-4 correction is smallest there), and over all
    slopes = np.diff(np.log(shift)) / np.diff(np.log(lengths))
    fit = np.polyfit(np.log(lengths), np.log(shift), 1)
    return {"preset": "fig3", "gamma": GAMMA, "params": params.as_dict(), "f_bulk_spinodal": bulk, "rows": rows,
            "shift": shift, "local_exponents": slopes, "fitted_exponent": fit[0], "fitted_prefactor": math.exp(fit[1]),
            "largest_pde_minus_dispersion": max(abs(r["f_pde"] - r["f_dispersion"]) for r in rows)}


def plot(data: dict):
    from matplotlib.figure import Figure

    figure = Figure(figsize=(6.4, 4.4), layout="constrained")
    axes = figure.subplots()
    L = np.array([row["L"] for row in data["rows"]])
    axes.loglog(L, data["shift"], "C0o", label="first branch point, PDE + SLEPc (P2)")
    dispersion = np.array([row["f_dispersion"] for row in data["rows"]]) - data["f_bulk_spinodal"]
    axes.loglog(L, dispersion, "k+", ms=10, label="dispersion relation $F k^2 + \\Phi_\\zeta = 0$")
    axes.loglog(L, data["fitted_prefactor"] * L ** data["fitted_exponent"], "C1--", lw=1,
                label=f"fit: exponent {data['fitted_exponent']:.4f}")
    axes.set_xlabel("box width $L$ (particle diameters)")
    axes.set_ylabel(r"$f_1(L) - f_s$")
    axes.set_title(f"finite-size spinodal, fig3, $\\Gamma$ = {data['gamma']}", fontsize=10)
    axes.legend(fontsize=8)
    return figure


def main(argv=None) -> dict:
    return run_study("finite_size_spinodal", __doc__, compute, plot, quick_points=4, points=7, argv=argv)


if __name__ == "__main__":
    main()
