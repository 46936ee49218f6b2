"""What the model's figures share: branches drawn solid where stable, dashed where unstable."""
from __future__ import annotations

import numpy as np

__all__ = ["plot_by_stability"]


def plot_by_stability(axes, x, y, stable, color: str, label: str, **style) -> None:
    """x, y as one line: the stretch from point i to point i + 1 solid where stable[i], dashed
    where not. Each piece ends at the first point of the next one, so that the line stays
    connected; the legend gets one entry per kind present ("LABEL, stable", "LABEL, unstable")."""
    x, y, stable = np.asarray(x, dtype=float), np.asarray(y, dtype=float), np.asarray(stable, dtype=bool)
    starts = [0, *(np.flatnonzero(stable[1:] != stable[:-1]) + 1)]
    ends = [*starts[1:], x.size]
    labelled = set()
    for start, end in zip(starts, ends):
        kind = "stable" if stable[start] else "unstable"
        piece = slice(start, end + 1)
        axes.plot(x[piece], y[piece], color=color, ls="-" if stable[start] else "--",
                  label=None if kind in labelled else f"{label}, {kind}", **style)
        labelled.add(kind)
