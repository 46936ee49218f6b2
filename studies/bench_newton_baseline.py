"""Benchmark: the engine's corrector against dolfinx's NewtonSolver on the same natural-parameter steps.

2D Bratu on the unit square (P1, `--cells` x `--cells`), lambda = 1.0, 1.5, ..., 6.0 (below the
fold at 6.808), each solve started from the previous solution, as natural-parameter
continuation does. Both Newton methods stop on the step (dolfinx's "incremental" criterion,
rtol 1e-10; the engine's step test at 1e-10 (1 + |x|) and its scaled residual at 1e-10, where
the step may be one bounded by the contraction of the two before it and left unsolved:
`newton.correct`), with the same linear solver:

* `direct`: MUMPS LU (dolfinx: of J; the engine: of the bordered matrix, the parameter's row and
  column included: what arclength continuation needs);
* `iterative`: GMRES + hypre BoomerAMG at rtol 1e-10 (the engine: its `bordering` strategy, block
  elimination around the same KSP, refined to 1e-12 on the whole bordered residual).

Printed per solver: the sweep's wall time and Newton iterations for each, the ratio engine /
dolfinx per sweep and per iteration (medians of `--repeats` sweeps after a warm-up, slowest
rank), and the largest difference of the solutions' means, which says both solved the same
problem.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from bifurcation import _compat, io
from bifurcation.linear_solvers import LinearSolverSettings
from bifurcation.newton import LinearSystem, State, correct
from studies.bratu import bratu_problem

LAMBDAS = np.arange(1.0, 6.0001, 0.5)


def _dolfinx_sweep(cells: int, solver: str) -> tuple[float, int, list[float]]:
    from dolfinx import fem
    from dolfinx.fem.petsc import NonlinearProblem
    from dolfinx.nls.petsc import NewtonSolver

    problem = bratu_problem(cells, dim=2)
    u, lam = problem.u, problem.parameters["lambda"]
    nonlinear = NonlinearProblem(problem.residual, u, bcs=problem.bcs)
    newton = NewtonSolver(MPI.COMM_WORLD, nonlinear)
    newton.convergence_criterion = "incremental"
    newton.rtol, newton.atol, newton.max_it = 1e-10, 1e-14, 50
    ksp = newton.krylov_solver
    if solver == "direct":
        ksp.setType("preonly")
        ksp.getPC().setType("lu")
        ksp.getPC().setFactorSolverType("mumps")
    else:
        ksp.setType("gmres")
        ksp.getPC().setType("hypre")
        ksp.setTolerances(rtol=1e-10, atol=0.0, max_it=1000)
    mean = fem.form(u * ufl.dx)
    u.x.array[:] = 0.0
    iterations, means = 0, []
    started = time.perf_counter()
    for value in LAMBDAS:
        lam.value = value
        n, converged = newton.solve(u)
        if not converged:
            raise RuntimeError(f"dolfinx NewtonSolver did not converge at lambda = {value}")
        iterations += n
        means.append(MPI.COMM_WORLD.allreduce(_compat.assemble_scalar(mean)))
    seconds = MPI.COMM_WORLD.allreduce(time.perf_counter() - started, op=MPI.MAX)
    return seconds, iterations, means


def _engine_sweep(cells: int, solver: str) -> tuple[float, int, list[float]]:
    problem = bratu_problem(cells, dim=2)
    settings = LinearSolverSettings("direct" if solver == "direct" else "bordering")
    system = LinearSystem(problem, "lambda", prefix=f"bench_baseline_{solver}_", solver_settings=settings)
    row = system.zero_state()
    row.p = 1.0
    x = system.zero_state()
    iterations, means = 0, []
    started = time.perf_counter()
    for value in LAMBDAS:
        guess = State(x.u, x.s, float(value))
        result = correct(system, guess, row, float(value), step_tolerance=1e-10, residual_tolerance=1e-10)
        if not result.converged:
            raise RuntimeError(f"the engine's corrector did not converge at lambda = {value}: {result.reason}")
        iterations += result.iterations
        x = result.state
        system.load(x)
        means.append(system.scalar(problem.functional_forms("u_mean")[0]))
    seconds = MPI.COMM_WORLD.allreduce(time.perf_counter() - started, op=MPI.MAX)
    system.destroy()
    return seconds, iterations, means


def measure(cells: int, repeats: int) -> dict:
    results = {}
    for solver in ("direct", "iterative"):
        entry = {}
        for name, sweep in (("dolfinx", _dolfinx_sweep), ("engine", _engine_sweep)):
            sweep(cells, solver)  # warm-up: JIT, first factorisation's analysis
            runs = [sweep(cells, solver) for _ in range(repeats)]
            times = [run[0] for run in runs]
            entry[name] = {"median_s": float(np.median(times)), "min_s": min(times), "max_s": max(times),
                           "iterations": runs[0][1], "means": runs[0][2]}
        d, e = entry["dolfinx"], entry["engine"]
        entry["ratio_sweep"] = e["median_s"] / d["median_s"]
        entry["ratio_per_iteration"] = (e["median_s"] / e["iterations"]) / (d["median_s"] / d["iterations"])
        entry["largest_mean_difference"] = float(np.max(np.abs(np.subtract(e["means"], d["means"]))))
        results[solver] = entry
    return results


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cells", type=int, default=200, help="cells per side of the unit square (default 200)")
    parser.add_argument("--repeats", type=int, default=3, help="timed sweeps after a warm-up (default 3)")
    args = parser.parse_args(argv)
    if args.cells < 2 or args.repeats < 1:
        parser.error("--cells must be >= 2 and --repeats >= 1")
    results = measure(args.cells, args.repeats)
    if io.is_root():
        unknowns = (args.cells + 1) ** 2
        print(f"2D Bratu, P1, {unknowns} dofs, {len(LAMBDAS)} natural-parameter steps, {MPI.COMM_WORLD.size} rank(s):")
        for solver, entry in results.items():
            d, e = entry["dolfinx"], entry["engine"]
            print(f"  {solver:9s} dolfinx NewtonSolver {d['median_s']:.3g} s [{d['min_s']:.3g}-{d['max_s']:.3g}], "
                  f"{d['iterations']} iterations; engine {e['median_s']:.3g} s [{e['min_s']:.3g}-{e['max_s']:.3g}], "
                  f"{e['iterations']} iterations; engine/dolfinx {entry['ratio_sweep']:.2f} per sweep, "
                  f"{entry['ratio_per_iteration']:.2f} per iteration; means agree to "
                  f"{entry['largest_mean_difference']:.1e}")
    return results


if __name__ == "__main__":
    main()
