"""The phase diagram of the vibrated monolayer (paper Fig. 3), and how binodal and spinodal meet.

Model: the fig3 preset (bbar = 0.9736: 60 Hz, d = 1 mm, alpha = 0.9; Gamma_1 = 0.6,
delta = 1.34/Gamma^2), with R = 0.0885 as in the experiments, and the paper's two variants:
elastic particles (R = 0) and the density-gradient heat flux.

Three curves bound three regions above the detachment line Gamma = Gamma_1:

* the binodal f_gas(Gamma), from the area rule Eq. (8) (forms/area_rule.py): a gas denser
  than it can coexist with a close-packed cluster;
* the spinodal f_s(Gamma), where dp_hom/df = 0: beyond it the uniform gas has negative
  compressibility and is unstable; between binodal and spinodal it is metastable;
* the critical point where both reach close packing. The spinodal gets there exactly where
  delta = delta0/Gamma^2 = 1, because near close packing p_hom ~ (zeta - 1)^(delta - 1)
  (forms/phase_diagram.py). So Gamma_c = sqrt(delta0), whatever R, and
  p_c = 2 n_c E_g(Gamma_c)/(1 + R/c). The study finds Gamma_c numerically and checks both.

The paper's statements, as numbers this study prints:
coexistence only for Gamma_1 < Gamma < Gamma_c; none for f < f_c (the binodal at
Gamma -> Gamma_1); the threshold Gamma grows with f (the binodal is monotonic); elastic and
inelastic binodals are close; the density-gradient flux changes little.

Near the critical point the study also measures how fast both curves approach close
packing, zeta - 1 ~ (Gamma_c - Gamma)^nu, from the last two decades of a geometric grid, and
compares with nu = 2 from the dominant balance: with T = theta E_g/(1 + R/c) (1 - O(1/K)) and a
collision rate K ~ (zeta - 1)^(delta/2 - 1), ln p_hom = C + (delta - 1) ln(zeta - 1)
- b (zeta - 1)^(1/2) + ..., whose maximum sits at (zeta_s - 1)^(1/2) = 2 (delta - 1)/b, and
delta - 1 is proportional to Gamma_c - Gamma. The binodal follows at a fixed ratio.
"""
from __future__ import annotations

import numpy as np

from forms.area_rule import binodal
from forms.homogeneous import spinodal
from forms.parameters import preset
from forms.phase_diagram import phase_diagram
from forms.plots.phase_diagram import figure
from studies._common import run_study


def _approach_exponent(distance, eps):
    """Slope of ln(zeta - 1) against ln(Gamma_c - Gamma) over the closest two decades."""
    near = distance < 100 * distance.min()
    return float(np.polyfit(np.log(distance[near]), np.log(eps[near]), 1)[0])


def compute(points: int = 100) -> dict:
    params = preset("fig3")
    diagram = phase_diagram(params, points=points)
    data = diagram.as_dict()
    crit = diagram.critical
    # The gap between the curves, on the main model's common Gamma grid.
    b = diagram.binodal
    data["gap"] = {"gamma": b.gamma, "f_spinodal_minus_f_gas": diagram.spinodal_f - b.f_gas}
    # Approach to the critical point on a geometric grid of Gamma_c - Gamma.
    distance = np.geomspace(1e-1, 1e-7, 4 * 6 + 1 if points >= 50 else 13)
    gamma = crit.gamma - distance
    approach = {"distance": distance}
    for name, model in {"R = 0.0885": params, "R = 0": params.replace(R=0.0)}.items():
        spin = spinodal(model, gamma)
        coexist = binodal(model, gamma, known_spinodal=spin)
        approach[name] = {"eps_spinodal": spin.eps, "eps_gas": coexist.eps_gas,
                          "nu_spinodal": _approach_exponent(distance, spin.eps),
                          "nu_binodal": _approach_exponent(distance, coexist.eps_gas)}
    data["critical_approach"] = approach
    # The paper's qualitative statements, as checkable numbers.
    elastic = diagram.variants["R = 0"][1]
    flux = diagram.variants["with density-gradient flux"][1]
    data["checks"] = {
        "binodal_increasing_in_gamma": bool(np.all(np.diff(b.f_gas) > 0)),
        "binodal_on_gas_side_of_spinodal": bool(np.all(b.f_gas < diagram.spinodal_f)),
        "max_f_gas_difference_elastic_vs_inelastic": float(np.max(np.abs(elastic.f_gas - b.f_gas))),
        "max_f_gas_difference_gradient_flux": float(np.max(np.abs(flux.f_gas - b.f_gas))),
        "critical_gamma_minus_sqrt_delta0": crit.gamma - crit.gamma_formula,
        "critical_p_relative_to_formula": crit.p / crit.p_formula - 1,
        "largest_binodal_error": float(max(b.error.max(), elastic.error.max(), flux.error.max())),
    }
    return data


def plot(data: dict):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 3.8), layout="constrained")
    left, middle, right = fig.subplots(1, 3)
    gamma = np.asarray(data["spinodal"]["gamma"])
    left.plot(gamma, data["spinodal"]["f"], "C3:", lw=1.8, label="spinodal")
    left.plot(data["binodal"]["gamma"], data["binodal"]["f"], "C0-", label="binodal (gas side)")
    left.axvline(data["critical"]["gamma"], color="k", lw=0.8, ls="--")
    left.set_xlabel(r"$\Gamma$")
    left.set_ylabel(r"$f$")
    left.set_title("spinodal and binodal")
    left.legend(fontsize=8)
    gap = data["gap"]
    middle.plot(gap["gamma"], gap["f_spinodal_minus_f_gas"], "C1")
    middle.set_xlabel(r"$\Gamma$")
    middle.set_ylabel(r"$f_s - f_{gas}$ (metastable window)")
    middle.set_title("gap between the curves")
    approach = data["critical_approach"]
    for color, name in (("C0", "R = 0.0885"), ("C2", "R = 0")):
        curve = approach[name]
        right.loglog(approach["distance"], curve["eps_spinodal"], color + ":",
                     label=rf"spinodal {name}, $\nu = {curve['nu_spinodal']:.2f}$")
        right.loglog(approach["distance"], curve["eps_gas"], color + "-",
                     label=rf"binodal {name}, $\nu = {curve['nu_binodal']:.2f}$")
    right.set_xlabel(r"$\Gamma_c - \Gamma$")
    right.set_ylabel(r"$1/f - 1$")
    right.set_title("approach to the critical point")
    right.legend(fontsize=7)
    diagram = figure(data)
    return {"phase_diagram.png": fig, "phase_diagram_fig3.png": diagram, "phase_diagram_fig3.pdf": diagram}


def main(argv=None) -> dict:
    return run_study("phase_diagram", __doc__, compute, plot, quick_points=30, points=100, argv=argv)


if __name__ == "__main__":
    main()
