"""Benchmark: the spatial problem's stability analysis, its cost and its accuracy.

1. Work against error. The first branch point of the 1D homogeneous branch (fig3, Gamma = 0.9,
   L = 100) and the lowest eigenvalue at f = 0.84, for P1 and P2 and a range of cells, each with
   its wall time; the error of the branch point against the dispersion relation (the 0D
   closures, no mesh) and of the eigenvalue against lambda(k) = -(F k^2 + Phi_zeta)/m. The same
   for a 2D rectangle (20 x 12) and its first (1, 0) mode.
2. Cost. One eigen-solve and one continuation step on 1D meshes of 1e3 and 1e5 cells and a 2D
   rectangle with ~1e5 unknowns, split into assembly, factorisation, solves, eigen-solve and
   Python; the eigen-solve also in units of one Newton iteration (the target: at most three).
3. Memory along a branch: the resident set size over 1000 continuation steps with an
   eigen-solve at every step (EPS, KSP and matrices are made once per branch).
"""
from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np

from bifurcation import io
from bifurcation.continuation import ContinuationSettings, continuation
from bifurcation.eigen import StabilitySolver
from bifurcation.newton import LinearSystem, correct
from forms.parameters import preset
from forms.spatial import Domain, dispersion, finite_size_spinodal, spatial_model

PARAMS = preset("fig3")


def _first_branch_point(domain: Domain, k: float) -> dict:
    target = finite_size_spinodal(PARAMS, k)
    window = 0.003
    started = time.perf_counter()
    model = spatial_model(PARAMS, domain, target - window)
    solver = StabilitySolver(model.problem)
    branch = continuation(model.problem, "f", (target - window, target + window),
                          ContinuationSettings(step=window / 2, max_step=window / 2), stability=solver)
    seconds = time.perf_counter() - started
    solver.destroy()
    return {"f": branch.branch_points[0].value, "error": abs(branch.branch_points[0].value - target), "seconds": seconds}


def _lowest_eigenvalue(domain: Domain, k: float) -> dict:
    """The eigenvalue of the mode k just before it turns unstable (there it is the one nearest zero)."""
    f = finite_size_spinodal(PARAMS, k) - 0.003
    model = spatial_model(PARAMS, domain, f)
    solver = StabilitySolver(model.problem)
    started = time.perf_counter()
    stability = solver.compute()
    seconds = time.perf_counter() - started
    solver.destroy()
    exact = float(dispersion(PARAMS, f, k))
    value = stability.eigenvalues.real[np.argmin(np.abs(stability.eigenvalues.real - exact))]
    return {"lambda": float(value), "error": abs(value - exact) / abs(exact), "seconds": seconds}


def work_precision(quick: bool) -> list[dict]:
    rows = []
    cases = [("1D", lambda n, p: Domain(1, "interval", 100.0, None, n, p), math.pi / 100.0,
              {1: [100, 200, 400, 800, 1600], 2: [50, 100, 200, 400]}),
             ("2D", lambda n, p: Domain(2, "rectangle", 20.0, None, n, p), math.pi / 20.0,
              {1: [10, 20, 40, 80], 2: [10, 20, 40]})]
    for name, domain_for, k, cells in cases:
        for degree, counts in cells.items():
            for n in counts[:3] if quick else counts:
                domain = domain_for(n, degree)
                _first_branch_point(domain, k)  # warm: JIT and first factorisations
                row = {"case": name, "degree": degree, "cells": n, "branch_point": _first_branch_point(domain, k),
                       "eigenvalue": _lowest_eigenvalue(domain, k)}
                rows.append(row)
                if io.is_root():
                    print(f"{name} P{degree} {n:6d} cells: branch point error {row['branch_point']['error']:.2e} "
                          f"({row['branch_point']['seconds']:.3f} s), lowest eigenvalue error "
                          f"{row['eigenvalue']['error']:.2e} ({1e3 * row['eigenvalue']['seconds']:.1f} ms)", flush=True)
    return rows


def cost(domain: Domain) -> dict:
    """One eigen-solve and one continuation step, with the split of their time."""
    model = spatial_model(PARAMS, domain, 0.84)
    system = LinearSystem(model.problem, "f")
    unit = system.zero_state()
    unit.p = 1.0
    correct(system, system.state(), unit, 0.84)  # warm
    before = dict(system.seconds)
    started = time.perf_counter()
    result = correct(system, system.state().axpy(1e-3, unit), unit, 0.841)
    newton_seconds = (time.perf_counter() - started) / max(result.iterations, 1)
    inside = {key: system.seconds[key] - before[key] for key in before}
    solver = StabilitySolver(model.problem)
    solver.compute()  # warm: symbolic factorisations
    assembled, eigen = solver.seconds["assemble"], solver.seconds["eigen"]
    started = time.perf_counter()
    stability = solver.compute()
    eigen_seconds = time.perf_counter() - started
    out = {"unknowns": model.problem.size() + 1, "newton_iterations": result.iterations,
           "seconds_per_newton_iteration": newton_seconds, "step_split": inside,
           "eigen_seconds": eigen_seconds, "eigen_split": {"assemble": solver.seconds["assemble"] - assembled,
                                                           "factor_and_solve": solver.seconds["eigen"] - eigen},
           "eigen_in_newton_iterations": eigen_seconds / newton_seconds, "eigen_restarts": stability.iterations}
    solver.destroy()
    system.destroy()
    return out


def _rss_mb() -> float:
    with open("/proc/self/statm") as handle:
        return int(handle.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def memory(steps: int) -> dict:
    """RSS along a long branch with an eigen-solve at every step (1D, 100 cells)."""
    model = spatial_model(PARAMS, Domain(1, "interval", 50.0, None, 100, 1), 0.3)
    solver = StabilitySolver(model.problem)
    samples = []
    settings = ContinuationSettings(step=1e-4, max_step=1e-4, min_step=1e-6, max_steps=steps)
    continuation(model.problem, "f", (0.3, 0.99), settings, stability=solver,
                 on_point=lambda system, point, state: samples.append((point.index, _rss_mb())))
    solver.destroy()
    index = np.array([i for i, _ in samples])
    rss = np.array([m for _, m in samples])
    late = index >= steps // 10
    growth = np.polyfit(index[late], rss[late], 1)[0] * 1000 if late.sum() > 2 else float("nan")
    return {"steps": int(index[-1]), "rss_mb_at_10_percent": float(rss[late][0]), "rss_mb_at_end": float(rss[-1]),
            "growth_mb_per_1000_steps": float(growth)}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(prog="python3 -m studies.bench_spatial", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", default=bool(os.environ.get("CI")))
    args = parser.parse_args(argv)
    data = {"work_precision": work_precision(args.quick)}
    sizes = [("1D, 1e3 cells", Domain(1, "interval", 250.0, None, 1000, 1)),
             ("1D, 1e5 cells", Domain(1, "interval", 25000.0, None, 100000, 1)),
             ("2D rectangle, ~1e5 unknowns", Domain(2, "rectangle", 60.0, None, 180 if args.quick else 400, 1))]
    data["cost"] = {}
    for name, domain in sizes[:2] if args.quick else sizes:
        row = data["cost"][name] = cost(domain)
        if io.is_root():
            split = ", ".join(f"{key} {1e3 * value:.1f} ms" for key, value in row["step_split"].items())
            print(f"{name} ({row['unknowns']} unknowns): Newton iteration {1e3 * row['seconds_per_newton_iteration']:.1f} ms "
                  f"({split} over {row['newton_iterations']} iterations); eigen-solve {1e3 * row['eigen_seconds']:.1f} ms "
                  f"= {row['eigen_in_newton_iterations']:.2f} Newton iterations "
                  f"(assembly {1e3 * row['eigen_split']['assemble']:.1f} ms, factorisation + Krylov-Schur "
                  f"{1e3 * row['eigen_split']['factor_and_solve']:.1f} ms, {row['eigen_restarts']} restarts)", flush=True)
    data["memory"] = memory(300 if args.quick else 1000)
    if io.is_root():
        m = data["memory"]
        print(f"memory over {m['steps']} steps with an eigen-solve each: {m['rss_mb_at_10_percent']:.1f} MB -> "
              f"{m['rss_mb_at_end']:.1f} MB ({m['growth_mb_per_1000_steps']:+.2f} MB per 1000 steps)", flush=True)
    return data


if __name__ == "__main__":
    main()
