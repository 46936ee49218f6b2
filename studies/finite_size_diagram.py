"""The finite-size phase diagram of the interval: how the box's spinodal and binodal approach the bulk's.

For L = 50, 100, 200, 400 (P2, 4 cells per particle diameter, fig3 preset) the two curves of
`forms.finite_size` are continued over Gamma, and their distance to the bulk curves is fitted
against L at each sampled Gamma:

* the first branch point of the homogeneous branch (the finite-size spinodal): the mode
  cos(pi x/L) turns unstable where F k^2 + dPhi/dzeta = 0, and dPhi/dzeta is linear in f near
  the bulk spinodal, so f_box - f_spinodal ~ C k^2 ~ L^-2 (the dispersion relation);
* the fold of the cluster branch (the finite-size binodal): a cluster of width W at a wall takes
  the mass W (1 - f_gas*) / L out of the gas, while the front's pull on the gas plateau decays
  like exp(-W/ell) with the width. The box's filling at a cluster of width W is then
  f(W) - f_gas* ~ a W / L + b exp(-W/ell), whose minimum over W (the fold) is at
  W* = ell ln(b L/(a ell)), with f_fold - f_gas* ~ (a ell / L)(1 + ln(b L/(a ell))):
  L^-1 up to a logarithm. The fit is f_fold - f_gas* = (A + B ln L)/L, beside a plain power law.

In 2D, the rectangle 30 x 18 (P2, 1 cell per diameter) against the interval of length 30: its
first mode is the stripe cos(pi x/L), the interval's cluster extruded, so that both of its curves
are the interval's up to the discretisation; and the half-disk of diameter 20 (P2 on curved cells,
1 cell per diameter), whose cluster sits at the curved wall, beside the interval of length 20.

The last part is the cost of the whole diagram at L = 100 (both curves, 21 values of Gamma
from 0.7 to 1.1), with its split between the branch point, the two curves and the switching,
wall-clock and process CPU (the machine may be shared).
"""
from __future__ import annotations

import time

import numpy as np

from forms.finite_size import FiniteSizeSettings, finite_size_diagram
from forms.parameters import preset
from forms.spatial import Domain, finite_size_spinodal
from studies._common import run_study

LENGTHS = (50.0, 100.0, 200.0, 400.0)
CELLS_PER_DIAMETER = 4


SHAPES_2D = (("rectangle", 30.0), ("half-disk", 20.0))  # with the length (side, diameter) of each


def _domain(length: float) -> Domain:
    return Domain(1, "interval", length, None, round(CELLS_PER_DIAMETER * length), 2)


def _two_d(params, points: int) -> list[dict]:
    """The curves on each 2D domain of SHAPES_2D (P2, 1 cell per diameter) and on the interval of
    its length, on `points` Gamma values from 0.85 to 0.95, with their differences and costs."""
    settings = FiniteSizeSettings(gamma_min=0.85, gamma_max=0.95, points=points)
    found = []
    for shape, length in SHAPES_2D:
        row = {"shape": shape, "length": length}
        for name, domain in (("interval", _domain(length)), (shape, Domain(2, shape, length, None, round(length), 2))):
            started = time.perf_counter()
            diagram = finite_size_diagram(params, domain, settings)
            row[name] = {"gamma": diagram.spinodal["gamma"], "spinodal": diagram.spinodal["f"],
                         "binodal": diagram.binodal["f"], "codim2": diagram.codim2, "stops": diagram.stops,
                         "seconds": time.perf_counter() - started}
            print(f"{shape} part, {name} L = {length:g}: {row[name]['seconds']:.1f} s", flush=True)
        for curve in ("spinodal", "binodal"):
            row[f"{curve}_difference"] = (np.array(row[shape][curve]) - np.array(row["interval"][curve])).tolist()
        # the 2D spinodal against the dispersion relation at the domain's own first mode
        k = Domain(2, shape, length, None, round(length), 2).neumann_modes(1)[0][0]
        row["spinodal_minus_dispersion"] = [f - finite_size_spinodal(params, k, g)
                                            for g, f in zip(row[shape]["gamma"], row[shape]["spinodal"])]
        found.append(row)
    return found


def compute(points: int = 5) -> dict:
    """The curves at every L on `points` Gamma values, the fitted laws, and the cost at L = 100."""
    params = preset("fig3")
    settings = FiniteSizeSettings(gamma_min=0.7, gamma_max=1.1, points=points)
    rows = []
    for length in LENGTHS:
        started = time.perf_counter()
        diagram = finite_size_diagram(params, _domain(length), settings)
        rows.append({"length": length, "gamma": diagram.spinodal["gamma"], "spinodal": diagram.spinodal["f"],
                     "binodal": diagram.binodal["f"], "stops": diagram.stops, "seconds": time.perf_counter() - started})
        print(f"L = {length:g}: {rows[-1]['seconds']:.1f} s", flush=True)
    bulk = diagram.bulk
    L = np.array(LENGTHS)
    fits = []
    for i, gamma in enumerate(bulk["gamma"]):
        spin = np.array([r["spinodal"][i] for r in rows]) - bulk["spinodal"][i]
        fold = np.array([r["binodal"][i] for r in rows]) - bulk["binodal"][i]
        fit = {"gamma": gamma, "spinodal_shift": spin.tolist(), "binodal_shift": fold.tolist()}
        if np.all(spin > 0):
            fit["spinodal_exponent"] = float(np.polyfit(np.log(L), np.log(spin), 1)[0])
            fit["spinodal_C"] = (spin * L**2).tolist()  # constant for an L^-2 law
        if np.all(fold > 0):
            fit["binodal_exponent"] = float(np.polyfit(np.log(L), np.log(fold), 1)[0])
            B, A = np.polyfit(np.log(L), fold * L, 1)  # f_fold - f_gas* = (A + B ln L)/L
            fit["binodal_log_law"] = {"A": float(A), "B": float(B),
                                      "max_relative_misfit": float(np.max(np.abs((A + B * np.log(L)) / L / fold - 1)))}
        fits.append(fit)
    two_d = _two_d(params, points)
    cost = _cost(params)
    return {"lengths": list(LENGTHS), "rows": rows, "bulk": bulk, "fits": fits, "two_d": two_d, "cost": cost}


def _cost(params) -> dict:
    settings = FiniteSizeSettings(gamma_min=0.7, gamma_max=1.1, points=21)
    wall, cpu = time.perf_counter(), time.process_time()
    diagram = finite_size_diagram(params, _domain(100.0), settings)
    return {"wall_s": time.perf_counter() - wall, "cpu_s": time.process_time() - cpu, "split_s": diagram.timing,
            "counts": diagram.counts, "points": settings.points, "stops": diagram.stops}


def report(data: dict) -> None:
    for fit in data["fits"]:
        print(f"Gamma = {fit['gamma']:.4g}")
        print("  L      spinodal shift   L^2 shift     binodal shift   L shift")
        for j, length in enumerate(data["lengths"]):
            s, b = fit["spinodal_shift"][j], fit["binodal_shift"][j]
            print(f"  {length:<6g} {s:.6e}   {s * length**2:.6g}   {b:.6e}   {b * length:.6g}")
        if "spinodal_exponent" in fit:
            print(f"  spinodal: f_box - f_bulk ~ L^{fit['spinodal_exponent']:.3f}")
        if "binodal_exponent" in fit:
            law = fit["binodal_log_law"]
            print(f"  binodal: power-law fit L^{fit['binodal_exponent']:.3f}; (A + B ln L)/L with A = {law['A']:.4g}, "
                  f"B = {law['B']:.4g}, largest relative misfit {law['max_relative_misfit']:.2g}")
    for row in data["two_d"]:
        print(f"{row['shape']} (L = {row['length']:g}) minus the interval of its length, at Gamma "
              + ", ".join(f"{g:.4g}" for g in row["interval"]["gamma"]))
        for curve in ("spinodal", "binodal"):
            print(f"  {curve}: " + ", ".join(f"{d:+.3e}" for d in row[f"{curve}_difference"])
                  + f"  ({row[row['shape']]['seconds']:.1f} s on the {row['shape']})")
        print(f"  {row['shape']} spinodal minus the dispersion relation at its first mode: "
              + ", ".join(f"{d:+.2e}" for d in row["spinodal_minus_dispersion"]))
    cost = data["cost"]
    split = ", ".join(f"{key} {value:.2f}" for key, value in cost["split_s"].items())
    print(f"whole diagram, L = 100, P2, {cost['points']} Gamma values: {cost['wall_s']:.2f} s wall, "
          f"{cost['cpu_s']:.2f} s CPU; split (s): {split}")
    for name, counts in cost["counts"].items():
        print(f"  {name}: {counts}")
    for row in data["rows"]:
        for stop in row["stops"]:
            print(f"  L = {row['length']:g}: {stop['curve']} ended at Gamma = {stop['gamma']:.6g}: {stop['reason']}")


def plot(data: dict):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(14.0, 4.4), layout="constrained")
    diagram, left, right = fig.subplots(1, 3)
    bulk = data["bulk"]
    diagram.plot(bulk["gamma"], bulk["spinodal"], "k-", label="bulk spinodal")
    diagram.plot(bulk["gamma"], bulk["binodal"], "k--", label="bulk binodal (area rule)")
    for i, row in enumerate(data["rows"]):
        diagram.plot(row["gamma"], row["spinodal"], "o-", color=f"C{i}", ms=3, lw=0.8, label=f"L = {row['length']:g}")
        diagram.plot(row["gamma"], row["binodal"], "s--", color=f"C{i}", ms=3, lw=0.8)
    for marker, row in zip("^v", data["two_d"]):
        shape = row[row["shape"]]
        diagram.plot(shape["gamma"], shape["binodal"], marker, color="k", mfc="none", ms=6,
                     label=f"{row['shape']} L = {row['length']:g} (binodal)")
    diagram.set(xlabel=r"$\Gamma$", ylabel=r"filling fraction $f$",
                title="box spinodal (o) and binodal (s) against the bulk's")
    diagram.legend(fontsize="x-small")
    L = np.array(data["lengths"])
    for i, fit in enumerate(data["fits"]):
        label = rf"$\Gamma = {fit['gamma']:.3g}$"
        left.loglog(L, fit["spinodal_shift"], "o-", color=f"C{i}", label=label)
        right.loglog(L, fit["binodal_shift"], "s-", color=f"C{i}", label=label)
    left.loglog(L, 0.5 * data["fits"][0]["spinodal_shift"][0] * (L / L[0]) ** -2, "k:", label=r"$L^{-2}$")
    right.loglog(L, 0.5 * data["fits"][0]["binodal_shift"][0] * (L / L[0]) ** -1, "k:", label=r"$L^{-1}$")
    left.set_title("first branch point - bulk spinodal")
    right.set_title("fold of the cluster branch - bulk binodal")
    for axes in (left, right):
        axes.set_xlabel("L")
        axes.legend(fontsize="small")
    return fig


def main(argv=None) -> dict:
    data = run_study("finite_size_diagram", __doc__, compute, plot, quick_points=3, points=5, argv=argv)
    report(data)
    return data


if __name__ == "__main__":
    main()
