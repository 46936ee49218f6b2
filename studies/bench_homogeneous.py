"""Benchmark: homogeneous states, vectorised bracketed Newton versus a per-point Brent baseline.

Both solve Phi(1/f; P) = 0 with the same closures on the same machine in one run; the
baseline is what one would write with scipy alone: `brentq` on Phi in ln P, point by point,
over a bracket wide enough for the whole valid range. Printed: time per point for each, the
speed-up ratio, and the largest relative difference between the two pressures.
"""
from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np
from scipy.optimize import brentq

from forms import closures as cl
from forms.homogeneous import homogeneous_state
from forms.parameters import preset


def brent_pressure(params, f: float, gamma: float) -> float:
    eps = (1.0 - f) / f
    k = cl.Coefficients.from_parameters(params, gamma)
    root = brentq(lambda lnP: cl.source(eps, math.exp(lnP), k), math.log(1e-90), math.log(1e8), xtol=1e-14, rtol=8.9e-16)
    return math.exp(root)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--points", type=int, default=2000 if os.environ.get("CI") else 20000)
    args = parser.parse_args(argv)
    params = preset("fig3")
    rng = np.random.default_rng(0)
    f = 1.0 / (1.0 + 10 ** rng.uniform(-6, 4, args.points))
    gamma = params.gamma1 + 10 ** rng.uniform(-6, 1, args.points)

    homogeneous_state(params, f[:10], gamma[:10])  # warm-up
    start = time.perf_counter()
    vectorised = homogeneous_state(params, f, gamma).p
    t_vectorised = (time.perf_counter() - start) / args.points

    baseline_points = min(args.points, 1000)
    start = time.perf_counter()
    baseline = np.array([brent_pressure(params, f[i], gamma[i]) for i in range(baseline_points)])
    t_baseline = (time.perf_counter() - start) / baseline_points
    difference = np.max(np.abs(vectorised[:baseline_points] / baseline - 1))

    result = {
        "points": args.points,
        "vectorised_us_per_point": 1e6 * t_vectorised,
        "brent_us_per_point": 1e6 * t_baseline,
        "speedup": t_baseline / t_vectorised,
        "max_relative_difference": float(difference),
    }
    print(f"homogeneous states, {args.points} random (f, Gamma) over the valid range (fig3 preset)")
    print(f"  vectorised bracketed Newton : {result['vectorised_us_per_point']:9.2f} us/point")
    print(f"  per-point brentq baseline   : {result['brent_us_per_point']:9.2f} us/point ({baseline_points} points)")
    print(f"  speed-up                    : {result['speedup']:9.1f} x")
    print(f"  max |P_newton/P_brent - 1|  : {difference:9.2e}")
    return result


if __name__ == "__main__":
    main()
