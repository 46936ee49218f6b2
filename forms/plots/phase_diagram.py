"""The phase diagram's figure (paper Fig. 3): binodals, spinodal and critical point in the (f, Gamma) plane."""
from __future__ import annotations

import numpy as np

__all__ = ["figure"]


def figure(data: dict):
    """The diagram (PhaseDiagram.as_dict() data) as a matplotlib Figure: Gamma up, f across, regions labelled."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 5.2), layout="constrained")
    axes = fig.add_subplot()
    params, crit = data["params"], data["critical"]
    gamma1 = params["gamma1"]
    axes.axhspan(0, gamma1, color="0.85", lw=0)
    axes.axhline(gamma1, color="0.4", lw=1)
    axes.text(0.03, gamma1 * 0.95, r"no detachment, $\Gamma < \Gamma_1$", va="center", fontsize=9)
    axes.set_xlim(0, 1.0)
    axes.set_xlabel(r"filling fraction $f = \langle n\rangle/n_c$")
    axes.set_ylabel(r"plate acceleration $\Gamma$")
    axes.set_title(rf"phase diagram ($\bar b = {params['bbar']:g}$, $\delta_0 = {params['delta0']:g}$, $\Gamma_1 = {gamma1:g}$)")
    if crit is None or not len(data["binodal"]["gamma"]):
        axes.set_ylim(0.9 * gamma1, gamma1 + 1.0)
        axes.text(0.5, gamma1 + 0.5, "uniform gas at every $\\Gamma > \\Gamma_1$:\nno coexistence", ha="center")
        return fig
    gamma_c = crit["gamma"]
    # Only computed points are drawn: the curves stop at their last Gamma (END_OFFSET below
    # Gamma_c, or at --gamma-max), and the critical point is a marker of its own.
    curves = [(rf"binodal, $R = {params['R']:g}$", "C0-", 1.8, data["binodal"])]
    styles = {"R = 0": "C0--", "with density-gradient flux": "C2-."}
    for name, variant in data["variants"].items():
        if variant["params"] == params:  # e.g. --R 0: the variant is the model itself, drawn once
            continue
        curves.append((f"binodal, {name}", styles.get(name, "C4-"), 1.2, variant["binodal"]))
    spin = {key: np.asarray(value, dtype=float) for key, value in data["spinodal"].items()}
    exists = np.isfinite(spin["f"])
    spin = {key: value[exists] for key, value in spin.items()}
    for label, style, width, curve in curves:
        axes.plot(curve["f"], curve["gamma"], style, lw=width, label=label)
    axes.plot(spin["f"], spin["gamma"], "C3:", lw=1.8, label="spinodal (dp/df = 0)")
    f_b, gamma_b = np.asarray(data["binodal"]["f"]), np.asarray(data["binodal"]["gamma"])
    axes.fill_betweenx(spin["gamma"], spin["f"], 1.0, color="C3", alpha=0.10, lw=0)
    axes.fill_betweenx(gamma_b, f_b, np.interp(gamma_b, spin["gamma"], spin["f"]), color="C0", alpha=0.10, lw=0)
    axes.plot([crit["f"]], [gamma_c], "ko", ms=5, label=rf"critical point, $\Gamma_c = {gamma_c:.4f}$")
    span = gamma_c - gamma1
    axes.text(0.5, gamma1 + 0.95 * span, "uniform gas", fontsize=10, ha="center")
    mid = gamma1 + 0.35 * span
    if gamma_b[-1] > mid:
        axes.text(np.interp(mid, gamma_b, f_b) + 0.02, mid, "coexistence\n(metastable gas)", fontsize=8, color="C0", va="center")
    low = gamma1 + 0.12 * span
    if spin["gamma"][-1] > low:
        axes.text(0.5 * (np.interp(low, spin["gamma"], spin["f"]) + 1.0), low, "unstable", fontsize=8, color="C3",
                  ha="center", va="center")
    axes.set_ylim(0.9 * gamma1, max(gamma_c + 0.15 * span, gamma1 + 0.1))
    axes.legend(loc="upper left", fontsize=8)
    _critical_inset(axes, curves, spin, gamma_c)
    return fig


def _critical_inset(axes, curves, spin, gamma_c) -> None:
    """Near Gamma_c the curves run along f = 1 in the main axes; the inset spreads them out
    with zeta - 1 = 1/f - 1 (about 1 - f there) on a log axis, down to 1e-300."""
    inset = axes.inset_axes([0.08, 0.36, 0.36, 0.30])  # where the gas is uniform, away from the curves
    for _, style, width, curve in curves:
        inset.plot(curve["eps_gas"], curve["gamma"], style, lw=width)
    inset.plot(spin["eps"], spin["gamma"], "C3:", lw=1.8)
    inset.axhline(gamma_c, color="k", lw=0.6)
    inset.set_xscale("log")
    inset.set_xlabel(r"$1/f - 1$", fontsize=7, labelpad=1)
    inset.set_ylabel(r"$\Gamma$", fontsize=7, labelpad=1)
    inset.tick_params(labelsize=6)
    inset.set_title(r"near $\Gamma_c$ (black line)", fontsize=7, pad=2)
