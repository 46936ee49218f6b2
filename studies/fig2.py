"""Fig. 2: the pressure of the homogeneous gas versus filling fraction, and where it falls.

The fig2 preset (bbar = 0.9736: 60 Hz, d = 1 mm, alpha = 0.9) at Gamma = 0.9. For each
filling fraction f the uniform steady state of Eqs. (4)-(5) fixes the pressure p(f).
The paper's observation is that p(f) has a maximum: beyond it dp/df < 0, a negative
compressibility, and the uniform state is unstable (the bulk spinodal). The study

* continues the homogeneous branch p(f) with the continuation engine (pseudo-arclength in f,
  the pressure a bordered scalar unknown, see forms/homogeneous_branch.py) from dilute gas
  to f = 1 - 1e-6, near close packing, and checks every point against the residuals of
  Eqs. (4)-(5) evaluated term by term;
* locates the spinodal on the branch as an event, the extremum of p, to 1e-10 in f: it is
  located by the engine, not read off a grid;
* computes dp/df by implicit differentiation of Phi(1/f; P) = 0 (complex-step partial
  derivatives of the same closures, the independent 0D code), checks it against a central
  finite difference of p(f), and compares the roots of dp/df (the 0D code's
  negative-compressibility interval) with the engine's spinodal.
"""
from __future__ import annotations

import numpy as np

from bifurcation.continuation import ContinuationSettings, continuation
from forms import closures as cl
from forms.homogeneous import balance_residuals, homogeneous_state, negative_compressibility, pressure_slope
from forms.homogeneous_branch import homogeneous_problem, spinodal_test
from forms.parameters import preset
from forms.plots.stability import plot_by_stability
from studies._common import run_study

GAMMA = 0.9


def compute(points: int = 400) -> dict:
    params = preset("fig2", gamma=GAMMA)
    # The branch from f = 1e-3 to 1 - 1e-6; the arclength step (in ln(zeta - 1), ln P and f)
    # is capped so that about `points` points are accepted.
    settings = ContinuationSettings(step=0.01, max_step=min(0.5, 25.0 / points), max_steps=20 * points)
    branch = continuation(homogeneous_problem(params, 1e-3, GAMMA), "f", (1e-3, 1.0 - 1e-6), settings,
                          events=[spinodal_test("f")])
    f, p = branch.values("f"), branch.values("p")
    # The residuals at the engine's states (zeta - 1 of the field itself: near close packing
    # the double f cannot resolve eps = (1 - f)/f to better than 1e-16/(1 - f) relative).
    eps = branch.values("eps")
    k = cl.Coefficients.from_parameters(params, GAMMA)
    residuals = np.maximum(*balance_residuals(eps, branch.values("T_h"), branch.values("E_v"), k))
    slope = pressure_slope(params, f)
    # Second method for the slope: central differences with a step relative to the
    # distance from the ends of (0, 1); error ~ h^2 p''', measured against max |dp/df|.
    h = 1e-4 * np.minimum(f, 1.0 - f)
    finite_difference = (homogeneous_state(params, f + h).p - homogeneous_state(params, f - h).p) / (2 * h)
    slope_error = np.max(np.abs(finite_difference - slope)) / np.abs(slope).max()
    intervals = negative_compressibility(params, GAMMA)
    spinodal = branch.events_of("spinodal")
    peak = {"f": spinodal[0].value, "p": spinodal[0].record["functionals"]["p"]} if spinodal else None
    return {
        "preset": "fig2",
        "params": params.as_dict(),
        "gamma": GAMMA,
        "f": f,
        "p": p,
        "dp_df": slope,
        "max_residual": float(residuals.max()),
        "slope_vs_finite_difference": float(slope_error),
        "negative_compressibility": [{"f_start": a, "f_stop": b} for a, b in intervals],
        "p_max": peak,
        "spinodal_engine_minus_0d": None if peak is None or not intervals else peak["f"] - intervals[0][0],
        "branch": {"points": len(f), "newton_iterations": int(sum(pt.newton_iterations for pt in branch.points)),
                   "stop_reason": branch.stop_reason},
    }


def plot(data: dict):
    from matplotlib.figure import Figure

    figure = Figure(figsize=(6.4, 5.6), layout="constrained")
    top, bottom = figure.subplots(2, 1, sharex=True, height_ratios=[3, 1.4])
    f, p, slope = (np.asarray(data[key]) for key in ("f", "p", "dp_df"))
    # Stability from the data: the homogeneous gas is unstable where its compressibility is negative.
    plot_by_stability(top, f, p, slope > 0, "C0", r"homogeneous $p(f)$")
    for axes in (top, bottom):
        for interval in data["negative_compressibility"]:
            axes.axvspan(interval["f_start"], interval["f_stop"], color="C3", alpha=0.12, lw=0)
    if data["p_max"] is not None:
        peak = data["p_max"]
        for axes in (top, bottom):
            axes.axvline(peak["f"], color="k", ls="--", lw=1)
        top.plot([peak["f"]], [peak["p"]], "ko", ms=4,
                 label=rf"maximum: $f = {peak['f']:.4f}$, $p = {peak['p']:.4f}$")
        top.text(peak["f"] + 0.01, 0.08 * peak["p"], "negative\ncompressibility\n" r"$dp/df < 0$", color="C3", fontsize=9)
    top.set_ylabel(r"pressure $p$")
    top.set_ylim(bottom=0)
    top.set_title(rf"homogeneous pressure at $\Gamma = {data['gamma']:g}$ (fig2 preset)")
    top.legend(loc="upper left")
    bottom.plot(f, slope, "C1")
    bottom.axhline(0, color="0.5", lw=0.8)
    # dp/df plunges as f -> 1; the axis shows the body of the curve and its sign change.
    bottom.set_ylim(-2.5 * slope.max(), 1.5 * slope.max())
    bottom.text(0.02, -2.3 * slope.max(), rf"minimum of $dp/df$: ${slope.min():.3g}$", ha="left", va="bottom", fontsize=8)
    bottom.set_ylabel(r"$dp/df$")
    bottom.set_xlabel(r"filling fraction $f = \langle n\rangle/n_c$")
    bottom.set_xlim(0, 1)
    return figure


def main(argv=None) -> dict:
    return run_study("fig2", __doc__, compute, plot, quick_points=120, points=400, argv=argv)


if __name__ == "__main__":
    main()
