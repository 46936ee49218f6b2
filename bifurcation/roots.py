"""Vectorised bracketed root finding for many independent scalar equations at once."""
from __future__ import annotations

from typing import Callable

import numpy as np

from bifurcation.errors import ConvergenceError

__all__ = ["bracketed_roots"]


def bracketed_roots(
    function: Callable[[np.ndarray, np.ndarray], np.ndarray],
    lo: np.ndarray,
    hi: np.ndarray,
    xtol: float = 1e-14,
    max_iterations: int = 200,
) -> np.ndarray:
    """Roots x of function(x, points) = 0 in [lo, hi], one per point, by the Illinois method.

    function(x, points) evaluates the equations of the points with indices `points` at x
    (arrays of the same length), so that converged points drop out of later evaluations.
    The values at lo and hi must have opposite signs. Stops when the bracket is narrower
    than xtol * max(1, |x|); raises ConvergenceError naming the first point that did not.
    """
    lo, hi = np.array(lo, dtype=float), np.array(hi, dtype=float)
    everything = np.arange(lo.size)
    f_lo, f_hi = _finite(function(lo, everything), lo, everything), _finite(function(hi, everything), hi, everything)
    if np.any(np.sign(f_lo) * np.sign(f_hi) > 0):
        first = int(np.flatnonzero(np.sign(f_lo) * np.sign(f_hi) > 0)[0])
        raise ConvergenceError(f"no sign change in [{float(lo[first])!r}, {float(hi[first])!r}] (point {first})")
    root = np.where(f_lo == 0, lo, np.where(f_hi == 0, hi, np.nan))
    active = np.flatnonzero(np.isnan(root))
    side = np.zeros(lo.size)  # which end was kept last: Illinois halves its value when kept twice
    for _ in range(max_iterations):
        if not active.size:
            return root
        a, b, fa, fb = lo[active], hi[active], f_lo[active], f_hi[active]
        x = (a * fb - b * fa) / (fb - fa)
        x = np.where((x > a) & (x < b), x, 0.5 * (a + b))
        fx = _finite(function(x, active), x, active)
        left = np.sign(fx) == np.sign(fa)  # root in [x, b]
        lo[active], f_lo[active] = np.where(left, x, a), np.where(left, fx, fa)
        hi[active], f_hi[active] = np.where(left, b, x), np.where(left, fb, fx)
        # Illinois: an end kept twice in a row has its value halved, so that it moves next time.
        f_hi[active] = np.where(left & (side[active] == 1.0), 0.5 * f_hi[active], f_hi[active])
        f_lo[active] = np.where(~left & (side[active] == -1.0), 0.5 * f_lo[active], f_lo[active])
        side[active] = np.where(left, 1.0, -1.0)
        done = (fx == 0) | (hi[active] - lo[active] <= xtol * np.maximum(1.0, np.abs(x)))
        root[active[done]] = x[done]
        active = active[~done]
    raise ConvergenceError(f"root not bracketed to {xtol:g} in {max_iterations} iterations (point {int(active[0])})")


def _finite(values, x, points):
    bad = ~np.isfinite(values)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise ConvergenceError(f"the function is not finite at x = {float(x[first])!r} (point {int(points[first])})")
    return values
