"""Verification of the continuation engine on the Bratu problem u'' + lambda exp(u) = 0.

On (0, 1) with u = 0 at both ends the solutions are known in closed form,
u = -2 ln(cosh((x - 1/2) theta/2) / cosh(theta/4)) with theta = sqrt(2 lambda) cosh(theta/4),
and the branch folds at lambda* = 3.513830719125161. On the unit square the fold is at
lambda* ~ 6.80812 (no closed form). The study

* continues the P1 (and P2) branch in lambda from lambda = 1 through the fold and back down
  to lambda = 0.5 on the upper branch, with the fold located as a sign change of the
  parameter component of the tangent;
* shows the located fold converging at the element's rate: error ~ h^2 for P1, h^4 for P2
  (the fold value is an eigenvalue-like quantity, superconvergent like the energy);
* in 2D, where no exact value exists, shows self-convergence (successive differences fall
  by 4 for P1) and the Richardson extrapolate against the literature value 6.80812.

It prints one JSON object. `--fold-only --dim D --cells N` prints only the fold there (this
is what the MPI agreement test runs under mpirun -n 1, 2, 3).
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np

from bifurcation import io
from bifurcation.continuation import ContinuationSettings, continuation
from bifurcation.events import Fold
from studies.bratu import LAMBDA_1D, bratu_problem

LAMBDA_2D = 6.80812


def fold(cells: int, dim: int = 1, degree: int = 1, step: float = 0.1) -> dict:
    """Continue from lambda = 1 (1D) or 0 (2D) past the fold; the fold and the last point."""
    problem = bratu_problem(cells, dim, degree=degree, lam=1.0 if dim == 1 else 0.0)
    bounds = (0.5, 4.0) if dim == 1 else (0.0, 7.5)
    settings = ContinuationSettings(step=step, max_step=0.5, max_steps=100 if dim == 1 else 30)
    branch = continuation(problem, "lambda", bounds, settings,
                          events=[Fold()])
    (event,) = branch.events_of("fold")
    return {
        "cells": cells,
        "degree": degree,
        "fold_lambda": event.value,
        "fold_u_mean": event.record["functionals"]["u_mean"],
        "points": len(branch.points),
        "newton_per_step": float(np.mean([p.newton_iterations for p in branch.points[1:]])),
        "last": {"lambda": float(branch.values("lambda")[-1]), "u_mean": float(branch.values("u_mean")[-1])},
        "lambda_after_fold_decreases": bool(np.all(np.diff(branch.values("lambda")[event.index + 1:]) < 0)),
    }


def rates(errors) -> list[float]:
    errors = np.asarray(errors)
    return list(np.log2(errors[:-1] / errors[1:]))


def compute(quick: bool) -> dict:
    cells_1d = (25, 50, 100, 200) if quick else (25, 50, 100, 200, 400, 800)
    p1 = [fold(n) for n in cells_1d]
    p2 = [fold(n, degree=2) for n in (8, 16, 32)]
    cells_2d = (8, 16, 32) if quick else (8, 16, 32, 64)
    two_d = [fold(n, dim=2, step=0.3) for n in cells_2d]
    e1 = [abs(r["fold_lambda"] - LAMBDA_1D) for r in p1]
    e2 = [abs(r["fold_lambda"] - LAMBDA_1D) for r in p2]
    lam2 = [r["fold_lambda"] for r in two_d]
    return {
        "exact_1d": LAMBDA_1D,
        "p1_1d": {"runs": p1, "errors": e1, "rates": rates(e1)},
        "p2_1d": {"runs": p2, "errors": e2, "rates": rates(e2)},
        "p1_2d": {"runs": two_d, "differences": list(np.abs(np.diff(lam2))),
                  "rates": rates(np.abs(np.diff(lam2))), "richardson": lam2[-1] - (lam2[-2] - lam2[-1]) / 3,
                  "literature": LAMBDA_2D},
    }


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(prog="python3 -m studies.verify_bratu", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", default=bool(os.environ.get("CI")))
    parser.add_argument("--fold-only", action="store_true", help="only the fold at --dim, --cells")
    parser.add_argument("--dim", type=int, default=1, choices=(1, 2))
    parser.add_argument("--cells", type=int, default=200)
    args = parser.parse_args(argv)
    if args.fold_only:
        from mpi4py import MPI

        data = {**fold(args.cells, args.dim, step=0.1 if args.dim == 1 else 0.3), "ranks": MPI.COMM_WORLD.size}
    else:
        data = compute(args.quick)
    if io.is_root():
        print(io.dumps(data, indent=1))
        sys.stdout.flush()
    return data


if __name__ == "__main__":
    main()
