"""Benchmark: the continuation engine on Bratu against the loop a FEniCSx user writes by hand.

Cases: 1D Bratu with 1e3, 1e4 and 1e5 P1 cells, 2D Bratu on a 256 x 256 triangulated square.
For each case the engine runs pseudo-arclength steps from lambda = 0 (default solvers for the
whole bordered matrix: KLU in 1D, MUMPS in 2D; the first point, which includes the JIT and the
symbolic factorisation, is not counted). Printed per case: milliseconds per accepted step,
Newton iterations per step, milliseconds per Newton iteration, and the share of the step
spent inside dolfinx/PETSc (assembly, factorisation, solves) against Python.

The baseline, in the same run on the same mesh: natural-parameter continuation with
dolfinx's NewtonSolver and MUMPS (`NonlinearProblem`, `ksp preonly`, `pc lu`, MUMPS), the
loop of the dolfinx demos; its figure is seconds per Newton iteration. The speed-up is the
ratio of seconds per Newton iteration, baseline over engine.
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

from bifurcation import io
from bifurcation.continuation import ContinuationSettings, continuation
from studies.bratu import bratu_problem


def engine(cells: int, dim: int, steps: int) -> dict:
    problem = bratu_problem(cells, dim, lam=0.0)
    # Warm-up: JIT, matrix pattern, symbolic factorisation; then the timed run from the same start.
    continuation(problem, "lambda", (0.0, 3.3), ContinuationSettings(step=0.1, max_steps=1))
    problem.x.set(0.0)
    problem.x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
    problem.set_parameter("lambda", 0.0)
    settings = ContinuationSettings(step=0.1, max_step=0.3, max_steps=steps)
    branch = continuation(problem, "lambda", (0.0, 3.3), settings)
    accepted = branch.points[1:]
    total = sum(point.seconds for point in accepted)
    iterations = sum(point.newton_iterations for point in accepted)
    inside = branch.seconds["assemble"] + branch.seconds["factor"] + branch.seconds["solve"]
    # the first point's share of PETSc time is not known separately: scale the total by the steps' share
    share = inside / branch.seconds["total"]
    return {
        "steps": len(accepted),
        "ms_per_step": 1e3 * total / len(accepted),
        "newton_per_step": iterations / len(accepted),
        "ms_per_newton": 1e3 * total / iterations,
        "petsc_share": share,
        "python_share": 1.0 - share,
        "seconds": branch.seconds,
        "lambda_last": float(branch.values("lambda")[-1]),
    }


def baseline(cells: int, dim: int, steps: int) -> dict:
    """Natural-parameter continuation with dolfinx's NewtonSolver and MUMPS."""
    from dolfinx.fem.petsc import NonlinearProblem
    from dolfinx.nls.petsc import NewtonSolver

    problem = bratu_problem(cells, dim, lam=0.0)
    nonlinear = NonlinearProblem(problem.residual, problem.u, bcs=problem.bcs)
    solver = NewtonSolver(problem.comm, nonlinear)
    solver.rtol, solver.atol, solver.max_it = 1e-10, 1e-12, 20
    ksp = solver.krylov_solver
    ksp.setType("preonly")
    ksp.getPC().setType("lu")
    ksp.getPC().setFactorSolverType("mumps")
    lam = problem.parameters["lambda"]
    lam.value = 0.1
    solver.solve(problem.u)  # warm-up (JIT)
    iterations, started = 0, time.perf_counter()
    for value in np.linspace(0.2, 3.3, steps):
        lam.value = value
        n, converged = solver.solve(problem.u)
        iterations += n
    total = time.perf_counter() - started
    return {"steps": steps, "ms_per_step": 1e3 * total / steps, "newton_per_step": iterations / steps,
            "ms_per_newton": 1e3 * total / iterations}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    quick = bool(os.environ.get("CI"))
    parser.add_argument("--steps", type=int, default=5 if quick else 10)
    parser.add_argument("--no-2d", action="store_true", help="skip the 256 x 256 case")
    args = parser.parse_args(argv)
    cases = [("1D Bratu, 1e3 cells", 1000, 1), ("1D Bratu, 1e4 cells", 10000, 1), ("1D Bratu, 1e5 cells", 100000, 1)]
    if not args.no_2d:
        cases.append(("2D Bratu, 256 x 256", 256, 2))
    results = {}
    root = io.is_root()
    for label, cells, dim in cases:
        mine = engine(cells, dim, args.steps)
        theirs = baseline(cells, dim, args.steps) if dim == 1 else None
        results[label] = {"engine": mine, "newton_solver_mumps": theirs,
                          "speedup_per_newton": None if theirs is None else theirs["ms_per_newton"] / mine["ms_per_newton"]}
        if root:
            print(f"{label} ({MPI.COMM_WORLD.size} rank(s)):")
            print(f"  engine    : {mine['ms_per_step']:9.2f} ms/step, {mine['newton_per_step']:.2f} Newton/step, "
                  f"{mine['ms_per_newton']:8.2f} ms/Newton, PETSc+dolfinx {100 * mine['petsc_share']:.0f}%, "
                  f"Python {100 * mine['python_share']:.0f}%")
            if theirs is not None:
                print(f"  NewtonSolver+MUMPS, natural parameter: {theirs['ms_per_step']:9.2f} ms/step, "
                      f"{theirs['newton_per_step']:.2f} Newton/step, {theirs['ms_per_newton']:8.2f} ms/Newton")
                print(f"  speed-up per Newton iteration: {results[label]['speedup_per_newton']:.1f} x")
    return results


if __name__ == "__main__":
    main()
