"""The figure of `granular-bif homogeneous-branch`: p against the continued parameter."""
from __future__ import annotations

import numpy as np

__all__ = ["figure"]


def figure(data: dict):
    """The branch (the command's JSON data) as a matplotlib Figure: p against the parameter,
    stable solid and unstable dashed, the spinodal marked."""
    from matplotlib.figure import Figure

    from forms.plots.stability import plot_by_stability

    fig = Figure(figsize=(6.0, 4.2), layout="constrained")
    axes = fig.subplots()
    name = data["param"]
    x = np.array([point[name] for point in data["points"]])
    p = np.array([point["p"] for point in data["points"]])
    if name == "f":
        # Stability from the data: unstable where dp/df < 0 (negative compressibility), the sign
        # of each step's dp/df standing for the point that starts it.
        slope = np.diff(p) / np.diff(x)
        plot_by_stability(axes, x, p, np.append(slope, slope[-1:]) > 0, "C0", "homogeneous branch", marker=".", ms=3, lw=1)
    else:  # dp/df at fixed f is not part of a branch continued in Gamma
        axes.plot(x, p, "C0.-", ms=3, lw=1, label="homogeneous branch (stability not computed along Gamma)")
    for s in data["special"]:
        axes.plot([s[name]], [s["p"]], "kD", label=f"{s['kind']}: {name} = {s[name]:.6g}")
    axes.set_xlabel({"f": r"filling fraction $f$", "gamma": r"$\Gamma$"}[name])
    axes.set_ylabel(r"pressure $p$")
    fixed = rf"$\Gamma = {data['params']['gamma']!r}$" if name == "f" else rf"$f = {data['points'][0]['f']!r}$"
    axes.set_title(f"homogeneous branch, preset {data['preset']}, {fixed}")
    axes.legend()
    return fig
