"""Fig. 1: how the plate's energy reaches the horizontal motion, versus driving Gamma.

At a fixed intermediate density (zeta = n_c/n = 2, i.e. f = 1/2) and the fig1 preset
(bbar = 0.4335: 40 Hz, d = 1 mm, alpha = 0.9), the homogeneous steady state of Eqs. (4)-(5)
gives the ratio E_v/T_h of vertical energy to horizontal temperature (main panel of the
paper's Fig. 1) and the pressure p(Gamma) (its inset).

What the paper's text says the figure must show:

* for small driving the vertical temperature is much larger than the horizontal one,
  Eq. (6): T_v/T_h = 1 + bbar lambda/(c sqrt(T_h E_v)) + R/c, and the middle term grows
  as Gamma -> Gamma_1;
* for large driving T_v/T_h -> 1 + R/c ("the two temperatures are almost equal");
* "for large Gamma the pressure increases linearly with Gamma".

The last claim is checked here quantitatively through the local exponent
d ln p / d ln Gamma. The dominant balance of Eq. (5) at very large Gamma is
bbar sqrt(E_g) ~ R T^(3/2)/lambda, so T, p ~ Gamma^(2/3) asymptotically when R > 0
(and ~ Gamma^2 when R = 0); the linear law is the behaviour over the experimental range
Gamma ~ 2-5, which is where the study measures the exponent.
"""
from __future__ import annotations

import numpy as np

from forms.homogeneous import homogeneous_state
from forms.parameters import preset
from studies._common import run_study

ZETA = 2.0
LINEAR_RANGE = (2.0, 5.0)


def compute(points: int = 200) -> dict:
    params = preset("fig1")
    # Points crowd towards small Gamma, where E_v/T_h varies fastest; below about 0.7 the
    # ratio diverges as Gamma -> Gamma_1 = 0.6 and would flatten the rest of the plot.
    gamma = 0.7 + (5.0 - 0.7) * np.linspace(0.0, 1.0, points) ** 2
    state = homogeneous_state(params, 1.0 / ZETA, gamma)
    lo, hi = LINEAR_RANGE
    in_range = (gamma >= lo) & (gamma <= hi)
    exponent, _ = np.polyfit(np.log(gamma[in_range]), np.log(state.p[in_range]), 1)
    slope, intercept = np.polyfit(gamma[in_range], state.p[in_range], 1)
    # Far beyond the plotted range: where T_v/T_h goes, and how fast.
    far = np.array([10.0, 100.0, 1000.0])
    far_state = homogeneous_state(params, 1.0 / ZETA, far)
    return {
        "preset": "fig1",
        "params": params.as_dict(),
        "zeta": ZETA,
        "gamma": gamma,
        "p": state.p,
        "T_h": state.T_h,
        "E_v": state.E_v,
        "T_v": state.T_v,
        "E_v_over_T_h": state.E_v / state.T_h,
        "T_v_over_T_h": state.T_v / state.T_h,
        "max_residual": float(state.residual.max()),
        "large_gamma_limit_T_v_over_T_h": 1.0 + params.R / params.c,
        "far_gamma": far,
        "far_T_v_over_T_h": far_state.T_v / far_state.T_h,
        "linear_range": list(LINEAR_RANGE),
        "pressure_exponent_in_linear_range": float(exponent),
        "pressure_linear_fit": {"slope": float(slope), "intercept": float(intercept)},
    }


def plot(data: dict):
    from matplotlib.figure import Figure

    figure = Figure(figsize=(6.4, 4.8), layout="constrained")
    axes = figure.add_subplot()
    gamma = np.asarray(data["gamma"])
    axes.plot(gamma, data["E_v_over_T_h"], "C0", label=r"$E_v/T_h$")
    axes.plot(gamma, data["T_v_over_T_h"], "C1--", label=r"$T_v/T_h$")
    axes.axhline(data["large_gamma_limit_T_v_over_T_h"], color="0.5", lw=0.8, ls=":",
                 label=r"$1 + R/c$ (large-$\Gamma$ limit of $T_v/T_h$)")
    axes.set_yscale("log")
    axes.set_xlabel(r"plate acceleration $\Gamma$")
    axes.set_ylabel("energy ratio")
    axes.set_title(rf"homogeneous state at $\zeta = {data['zeta']:g}$ (fig1 preset)")
    axes.legend(loc="upper right")
    inset = axes.inset_axes([0.42, 0.3, 0.4, 0.35])
    inset.plot(gamma, data["p"], "C2")
    fit = data["pressure_linear_fit"]
    lo, hi = data["linear_range"]
    inset.plot([lo, hi], [fit["slope"] * lo + fit["intercept"], fit["slope"] * hi + fit["intercept"]], "k:", lw=1)
    inset.set_xlabel(r"$\Gamma$", fontsize=8)
    inset.set_ylabel(r"pressure $p$", fontsize=8)
    inset.tick_params(labelsize=7)
    inset.text(0.05, 0.85, rf"$d\ln p/d\ln\Gamma = {data['pressure_exponent_in_linear_range']:.2f}$ on [{lo:g}, {hi:g}]",
               transform=inset.transAxes, fontsize=7)
    return figure


def main(argv=None) -> dict:
    return run_study("fig1", __doc__, compute, plot, quick_points=60, points=200, argv=argv)


if __name__ == "__main__":
    main()
