"""Fig. 2: the pressure of the homogeneous gas versus filling fraction, and where it falls.

The fig2 preset (bbar = 0.9736: 60 Hz, d = 1 mm, alpha = 0.9) at Gamma = 0.9. For each
filling fraction f the uniform steady state of Eqs. (4)-(5) fixes the pressure p(f).
The paper's observation is that p(f) has a maximum: beyond it dp/df < 0, a negative
compressibility, and the uniform state is unstable (the bulk spinodal). The study

* computes p(f) from dilute gas to f = 1 - 1e-6, near close packing;
* computes dp/df by implicit differentiation of Phi(1/f; P) = 0 (complex-step partial
  derivatives of the same closures), and checks it against a central finite difference
  of p(f);
* locates the end(s) of the negative-compressibility interval as roots of dp/df, marks
  that interval and the maximum of p in the plot (the paper's dashed line).
"""
from __future__ import annotations

import numpy as np

from forms.homogeneous import homogeneous_state, negative_compressibility, pressure_slope
from forms.parameters import preset
from studies._common import run_study

GAMMA = 0.9


def compute(points: int = 400) -> dict:
    params = preset("fig2", gamma=GAMMA)
    # Uniform in f for the body of the curve, geometric towards close packing.
    f = np.unique(np.concatenate([np.linspace(1e-3, 0.99, points), 1.0 - np.geomspace(1e-2, 1e-6, points // 4)]))
    state = homogeneous_state(params, f)
    slope = pressure_slope(params, f)
    # Second method for the slope: central differences with a step relative to the
    # distance from the ends of (0, 1); error ~ h^2 p''', measured against max |dp/df|.
    h = 1e-4 * np.minimum(f, 1.0 - f)
    finite_difference = (homogeneous_state(params, f + h).p - homogeneous_state(params, f - h).p) / (2 * h)
    slope_error = np.max(np.abs(finite_difference - slope)) / np.abs(slope).max()
    intervals = negative_compressibility(params, GAMMA)
    spinodal = intervals[0][0] if intervals else None
    peak = homogeneous_state(params, spinodal) if spinodal is not None else None
    return {
        "preset": "fig2",
        "params": params.as_dict(),
        "gamma": GAMMA,
        "f": f,
        "p": state.p,
        "dp_df": slope,
        "max_residual": float(state.residual.max()),
        "slope_vs_finite_difference": float(slope_error),
        "negative_compressibility": [{"f_start": a, "f_stop": b} for a, b in intervals],
        "p_max": None if peak is None else {"f": spinodal, "p": float(peak.p)},
    }


def plot(data: dict):
    from matplotlib.figure import Figure

    figure = Figure(figsize=(6.4, 5.6), layout="constrained")
    top, bottom = figure.subplots(2, 1, sharex=True, height_ratios=[3, 1.4])
    f, p, slope = (np.asarray(data[key]) for key in ("f", "p", "dp_df"))
    top.plot(f, p, "C0", label=r"homogeneous $p(f)$")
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
    bottom.text(0.99, -2.3 * slope.max(), rf"$\min dp/df = {slope.min():.3g}$", ha="right", va="bottom", fontsize=8)
    bottom.set_ylabel(r"$dp/df$")
    bottom.set_xlabel(r"filling fraction $f = \langle n\rangle/n_c$")
    bottom.set_xlim(0, 1)
    return figure


def main(argv=None) -> dict:
    return run_study("fig2", __doc__, compute, plot, quick_points=120, points=400, argv=argv)


if __name__ == "__main__":
    main()
