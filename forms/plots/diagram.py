"""The figure of `granular-bif diagram`, drawn from its JSON: p against f on every branch, coloured
by its number of fronts, solid where stable, dashed where unstable, dotted where marginal (no
eigenvalue above the resolution floor, some within it: neither stable nor unstable); beside it
the unstable count against f. Mirror images share their branch's curve and are not drawn again."""
from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["figures", "diagram_figure", "styles"]

STYLES = {"stable": "-", "unstable": "--", "marginal": ":"}


def styles(points: dict) -> list[str]:
    """Per point: "unstable" (an eigenvalue above the floor), "marginal" (none above, some within
    it) or "stable"."""
    return ["unstable" if n > 0 else "marginal" if marginal else "stable"
            for n, marginal in zip(points["n_unstable"], points["marginal"])]


def _pieces(axes, x, y, kinds, color, label) -> None:
    """x, y as one connected line, each stretch in the style of its first point's kind."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    starts = [0, *(i for i in range(1, len(kinds)) if kinds[i] != kinds[i - 1])]
    ends = [*starts[1:], len(kinds)]
    for start, end in zip(starts, ends):
        axes.plot(x[start:end + 1], y[start:end + 1], color=color, ls=STYLES[kinds[start]], label=label)
        label = None


def diagram_figure(data: dict):
    """The matplotlib Figure of a diagram's JSON."""
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    figure = Figure(figsize=(11.0, 4.4), layout="constrained")
    left, right = figure.subplots(1, 2)
    colours = [f"C{i}" for i in range(10)]
    for branch in data["branches"]:
        if branch["mirror_of"] is not None or not branch["points"].get("f"):
            continue
        p = branch["points"]
        colour = "k" if branch["kind"] == "homogeneous" else colours[branch["fronts"] % 10]
        n = branch["fronts"]
        name = "homogeneous" if branch["kind"] == "homogeneous" else f"{n} front{'s' * (n > 1)}, sign {branch['sign']:+d}"
        kinds = styles(p)
        _pieces(left, p["f"], p["p"], kinds, colour, name)
        _pieces(right, p["f"], p["n_unstable"], kinds, colour, None)
        for bp in branch["branch_points"]:
            if "mode" in bp:
                left.plot([bp["f"]], [bp["p"]], "o", color=colour, mfc="none")
    left.set_xlabel("f")
    left.set_ylabel("p")
    left.legend(fontsize="small", ncol=2)
    right.set_xlabel("f")
    right.set_ylabel("unstable eigenvalues on [0, L]")
    right.legend([Line2D([], [], color="grey", ls=ls) for ls in STYLES.values()], list(STYLES), fontsize="small")
    d = data["domain"]
    figure.suptitle(f"L = {d['length']:g}, Gamma = {data['gamma']:g} ({d['cells']} cells, P{d['degree']})")
    return figure


def figures(data: dict) -> dict:
    """{"diagram.png": writer}, as `bifurcation.cli.Report` takes them."""
    return {"diagram.png": lambda path: diagram_figure(data).savefig(Path(path), format="png", dpi=120)}
