"""Benchmark: the parts of a Newton iteration, and the memory bandwidth beside them, for strong scaling.

Run once alone and once under `mpirun -n 2`, one after the other, a few times over: the speed-up
of each part is the quotient of its times in two runs. On the granular system of
`studies.bench_scaling` (its P1 rectangle of about `--unknowns` field dofs, the perturbed gas at
f = 0.6), the median of `--repeats` calls after one warm-up, slowest rank:

* F alone (`assemble_vector` of the residual form, ghosts summed): element kernels that compute
  far more than they load;
* J (zeroed, assembled with its Dirichlet rows, and its MatAssembly);
* a Poisson form (grad u . grad v + u v) on J's space into J's sparsity: the same insertion with
  almost no kernel, so that its time is that of streaming values into the matrix;
* hypre BoomerAMG's set-up on J, and GMRES preconditioned by it (rtol 1e-10) from a random
  right-hand side;

and beside them a triad a = b + c on 40e6 doubles (three arrays of 320 MB), in one rank alone
(the others wait) and in every rank at once: the memory bandwidth one process gets, and the one
all get together. On a machine whose memory other work shares, the second changes from minute to
minute, and with it the speed-up of the parts that stream memory.

    python -m studies.bench_parts --unknowns 1e6
    mpirun -n 2 python -m studies.bench_parts --unknowns 1e6
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

from bifurcation import io
from forms.parameters import preset
from forms.spatial import spatial_model
from studies._common import save
from studies.bench_scaling import FILLING, GAMMA, _perturb, _timed, rectangle

TRIAD_DOUBLES = 40_000_000


def _triad_bandwidth(comm, together: bool, repeats: int = 8) -> float:
    """GB/s of a = b + c in one process (rank 0 while the others wait), or summed over all
    ranks running it at once; best of `repeats`."""
    runs = together or comm.rank == 0
    best = np.inf
    if runs:
        a, b, c = (np.ones(TRIAD_DOUBLES) for _ in range(3))
    comm.Barrier()
    for _ in range(repeats):
        if runs:
            started = time.perf_counter()
            np.add(b, c, out=a)
            best = min(best, time.perf_counter() - started)
        comm.Barrier()
    rate = 3 * 8 * TRIAD_DOUBLES / best / 1e9 if runs else 0.0
    return float(comm.allreduce(rate, op=MPI.SUM))


def measure(unknowns: float, repeats: int) -> dict:
    import ufl
    from dolfinx.fem.petsc import assemble_matrix, assemble_vector, create_matrix

    from bifurcation import _compat

    comm = MPI.COMM_WORLD
    domain = rectangle(unknowns)
    model = spatial_model(preset("fig3"), domain, FILLING, GAMMA)
    _perturb(model, domain)
    problem = model.problem
    space = problem.u.function_space
    u, v = ufl.TrialFunction(space), ufl.TestFunction(space)
    poisson = _compat.compile_form(ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx + ufl.inner(u, v) * ufl.dx)
    J, P = create_matrix(problem.jacobian), create_matrix(poisson)
    b = assemble_vector(problem.F)

    def residual():
        with b.localForm() as local:
            local.set(0.0)
        assemble_vector(b, problem.F)
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)

    def into(matrix, form, bcs=()):
        def assemble():
            matrix.zeroEntries()
            assemble_matrix(matrix, form, bcs=list(bcs))
            matrix.assemble()
        return assemble

    jacobian = into(J, problem.jacobian, problem.bcs)
    times = {"F": _timed(residual, repeats), "J": _timed(jacobian, repeats),
             "poisson_form": _timed(into(P, poisson), repeats)}
    ksp = PETSc.KSP().create(comm)
    ksp.setOptionsPrefix("bench_parts_")
    rhs, x = J.createVecLeft(), J.createVecRight()
    rhs.setRandom()

    def setup():
        ksp.reset()
        ksp.setType("gmres")
        ksp.getPC().setType("hypre")
        ksp.setTolerances(rtol=1e-10, max_it=1000)
        ksp.setOperators(J)
        ksp.setUp()

    times["amg_setup"] = _timed(setup, repeats)
    times["gmres"] = _timed(lambda: ksp.solve(rhs, x), repeats)
    iterations, reason = ksp.getIterationNumber(), ksp.getConvergedReason()
    if reason < 0:
        raise RuntimeError(f"GMRES + BoomerAMG failed (reason {reason})")
    for obj in (ksp, J, P, b, rhs, x):
        obj.destroy()
    return {"unknowns": int(problem.size()), "length": domain.length, "ranks": comm.size,
            "gmres_iterations": int(iterations), "seconds": times,
            "triad_gb_per_s": {"one_process": _triad_bandwidth(comm, False),
                               "all_at_once": _triad_bandwidth(comm, True)}}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--unknowns", type=float, default=1e6, help="field size (default 1e6)")
    parser.add_argument("--repeats", type=int, default=5, help="timed calls per part after a warm-up (default 5)")
    parser.add_argument("--out", type=Path, default=Path("results"), help="folder of bench_parts_<ranks>.json")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f"--repeats {args.repeats} must be >= 1")
    if not 1e2 <= args.unknowns <= 1e7:
        parser.error(f"--unknowns {args.unknowns:g} must lie in [1e2, 1e7]")
    result = measure(args.unknowns, args.repeats)
    if io.is_root():
        parts = ", ".join(f"{key} {value['median']:.3g} s [{value['min']:.3g}-{value['max']:.3g}]"
                          for key, value in result["seconds"].items())
        triad = result["triad_gb_per_s"]
        print(f"N = {result['unknowns']} on {result['ranks']} rank(s): {parts}; GMRES {result['gmres_iterations']} "
              f"iterations; triad {triad['one_process']:.1f} GB/s in one process, {triad['all_at_once']:.1f} GB/s "
              f"in all at once", flush=True)
    save(args.out, f"bench_parts_{result['ranks']}", result, {})
    return result


if __name__ == "__main__":
    main()
