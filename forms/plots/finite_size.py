"""The figure of `granular-bif finite-size-diagram`: the bulk diagram with the box's curves over
it, and the metastable window f_spinodal - f_binodal against Gamma for the box and the bulk."""
from __future__ import annotations

import numpy as np

__all__ = ["figure"]


def figure(data: dict):
    """The command's JSON data as a matplotlib Figure of two panels: (Gamma, f) with the bulk and
    box curves; the window f_spinodal - f_binodal against Gamma."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10.0, 4.2), layout="constrained")
    diagram, window = fig.subplots(1, 2)
    bulk = data["bulk"]
    gamma = np.array(bulk["gamma"])
    spin, bino = np.array(bulk["spinodal"], dtype=float), np.array(bulk["binodal"], dtype=float)
    diagram.plot(gamma, spin, "C0-", label="spinodal (bulk)")
    diagram.plot(gamma, bino, "C1-", label="binodal (bulk, area rule)")
    length = data["domain"]["length"]
    box_s = np.array(data["spinodal"]["f"], dtype=float) if data["spinodal"] else np.full_like(gamma, np.nan)
    box_b = np.array(data["binodal"]["f"], dtype=float) if data["binodal"] else np.full_like(gamma, np.nan)
    diagram.plot(gamma, box_s, "C0o--", ms=3, label=f"first branch point (L = {length:g})")
    diagram.plot(gamma, box_b, "C1s--", ms=3, label=f"fold of the cluster branch (L = {length:g})")
    unresolved = data.get("resolution", {}).get("unresolved", [])
    for name, values in (("spinodal", box_s), ("binodal", box_b)):
        marked = [(gamma[i], values[i]) for i in range(len(gamma))
                  if np.isfinite(values[i]) and any(u["curve"] == name and u["gamma"] == gamma[i] for u in unresolved)]
        if marked:
            diagram.plot(*zip(*marked), "x", color="C3", ms=9, mew=2,
                         label=f"{name}: not resolved (moves on half the cells)")
    labelled = set()
    for point in data["codim2"]:
        label = f"{point['kind']} ({point['curve']})"
        diagram.plot([point["gamma"]], [point["f"]], "kD", label=None if label in labelled else label)
        labelled.add(label)
    diagram.set_xlabel(r"$\Gamma$")
    diagram.set_ylabel(r"filling fraction $f$")
    diagram.set_title(f"phase diagram, preset {data['preset']}")
    diagram.legend(fontsize="small")
    window.plot(gamma, spin - bino, "k-", label="bulk")
    window.plot(gamma, box_s - box_b, "ko--", ms=3, label=f"box, L = {length:g}")
    window.set_xlabel(r"$\Gamma$")
    window.set_ylabel(r"$f_\mathrm{spinodal} - f_\mathrm{binodal}$")
    window.set_title("metastable window")
    window.legend(fontsize="small")
    return fig
