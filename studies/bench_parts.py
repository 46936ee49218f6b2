"""Benchmark: strong scaling of a Newton iteration and of its parts, one rank against all, call by call.

Under `mpirun -n 2` (or more ranks), two copies of the granular system of `studies.bench_scaling`
are built: one on rank 0 alone (MPI.COMM_SELF) and one distributed over all ranks, each on its P1
rectangle of about `--unknowns` field dofs at the perturbed gas f = 0.6. Each part is then timed
on the first copy (the other ranks sleep at a barrier) and straight after on the second, `--repeats`
times after a warm-up of each, and the speed-up is taken pair by pair: both calls of a pair see
the machine in the same state. On a machine whose cores and memory other work shares, a
speed-up from two separate launches moves by more than the figure itself (docs/engine.md). The
parts:

* F alone (`assemble_vector` of the residual form, ghosts summed): element kernels that compute
  far more than they load;
* J (zeroed, assembled with its Dirichlet rows, and its MatAssembly);
* a Poisson form (grad u . grad v + u v) on J's space into J's sparsity: the same insertion with
  almost no kernel, so that its time is that of streaming values into the matrix;
* hypre BoomerAMG's set-up on J, and GMRES preconditioned by it (rtol 1e-10) from a random
  right-hand side;
* a whole Newton iteration of the continuation's corrector with the `krylov` strategy (as
  `studies.bench_scaling` times it);

and beside them a triad a = b + c on 40e6 doubles (three arrays of 320 MB), in rank 0 alone and in
every rank at once: the memory bandwidth one process gets, and the one all get together.
On one rank only the times are printed.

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
from bifurcation.linear_solvers import LinearSolverSettings
from bifurcation.newton import LinearSystem
from forms.parameters import preset
from forms.spatial import spatial_model
from studies._common import save
from studies.bench_scaling import FILLING, GAMMA, _newton_iteration, _perturb, _summary, rectangle

TRIAD_DOUBLES = 40_000_000
PARTS = ("F", "J", "poisson_form", "amg_setup", "gmres", "newton_krylov")


class _Parts:
    """The parts of one copy of the system on `comm`, each a call; destroy() frees them."""

    def __init__(self, comm, unknowns: float):
        import ufl
        from dolfinx.fem.petsc import assemble_matrix, assemble_vector, create_matrix

        from bifurcation import _compat

        domain = rectangle(unknowns)
        model = spatial_model(preset("fig3"), domain, FILLING, GAMMA, comm=comm)
        _perturb(model, domain)
        problem = self.problem = model.problem
        space = problem.u.function_space
        u, v = ufl.TrialFunction(space), ufl.TestFunction(space)
        poisson = _compat.compile_form(ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx + ufl.inner(u, v) * ufl.dx)
        self.J, self.P = create_matrix(problem.jacobian), create_matrix(poisson)
        self.b = assemble_vector(problem.F)
        self.system = LinearSystem(problem, "f", prefix="bench_parts_newton_",
                                   solver_settings=LinearSolverSettings("krylov"))
        self.ksp = PETSc.KSP().create(comm)
        self.ksp.setOptionsPrefix("bench_parts_")
        self.rhs, self.x = self.J.createVecLeft(), self.J.createVecRight()
        self.rhs.setRandom()

        def residual():
            with self.b.localForm() as local:
                local.set(0.0)
            assemble_vector(self.b, problem.F)
            self.b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)

        def into(matrix, form, bcs=()):
            def assemble():
                matrix.zeroEntries()
                assemble_matrix(matrix, form, bcs=list(bcs))
                matrix.assemble()
            return assemble

        def setup():
            self.ksp.reset()
            self.ksp.setType("gmres")
            self.ksp.getPC().setType("hypre")
            self.ksp.setTolerances(rtol=1e-10, max_it=1000)
            self.ksp.setOperators(self.J)
            self.ksp.setUp()

        def gmres():
            self.ksp.solve(self.rhs, self.x)
            if self.ksp.getConvergedReason() < 0:
                raise RuntimeError(f"GMRES + BoomerAMG failed (reason {self.ksp.getConvergedReason()})")

        jacobian = into(self.J, problem.jacobian, problem.bcs)
        jacobian()  # J's values for BoomerAMG, whichever part runs first
        self.calls = {"F": residual, "J": jacobian,
                      "poisson_form": into(self.P, poisson), "amg_setup": setup, "gmres": gmres,
                      "newton_krylov": _newton_iteration(self.system)}

    def destroy(self) -> None:
        for obj in (self.ksp, self.J, self.P, self.b, self.rhs, self.x):
            obj.destroy()
        self.system.destroy()


def _idle_barrier(comm) -> None:
    """A barrier at which the ranks that arrive first sleep: Open MPI's own polls, and a polling
    rank takes a share of the core or memory that rank 0 is timed on where the two virtual cores
    share hardware."""
    request = comm.Ibarrier()
    while not request.Test():
        time.sleep(1e-3)


def _pairs(comm, alone, together, repeats: int) -> tuple[list[float], list[float]]:
    """Seconds of `alone` (rank 0; None elsewhere) and of `together` (all ranks, the slowest),
    in turn, after a warm-up of each."""
    times_alone, times_together = [], []
    for run in range(repeats + 1):
        comm.Barrier()
        if comm.rank == 0:
            started = time.perf_counter()
            alone()
            elapsed = time.perf_counter() - started
        _idle_barrier(comm)
        started = time.perf_counter()
        together()
        elapsed_together = comm.allreduce(time.perf_counter() - started, op=MPI.MAX)
        if run > 0:
            times_alone.append(comm.bcast(elapsed if comm.rank == 0 else None))
            times_together.append(elapsed_together)
    return times_alone, times_together


def _triad_bandwidth(comm, together: bool, repeats: int = 8) -> float:
    """GB/s of a = b + c in one process (rank 0 while the others sleep), or summed over all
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
        _idle_barrier(comm)
    rate = 3 * 8 * TRIAD_DOUBLES / best / 1e9 if runs else 0.0
    return float(comm.allreduce(rate, op=MPI.SUM))


def measure(unknowns: float, repeats: int) -> dict:
    comm = MPI.COMM_WORLD
    shared = _Parts(comm, unknowns)
    alone = _Parts(MPI.COMM_SELF, unknowns) if comm.size > 1 and comm.rank == 0 else None
    entry = {"unknowns": int(shared.problem.size()), "ranks": comm.size, "parts": {}}
    try:
        for name in PARTS:
            if comm.size == 1:
                times, _ = _pairs(comm, shared.calls[name], lambda: None, repeats)
                entry["parts"][name] = {"alone": _summary(times)}
                continue
            times_alone, times_together = _pairs(comm, alone.calls[name] if alone else None, shared.calls[name],
                                                 repeats)
            speed_ups = [a / b for a, b in zip(times_alone, times_together)]
            entry["parts"][name] = {"alone": _summary(times_alone), "together": _summary(times_together),
                                    "speed_up": _summary(speed_ups), "speed_ups": speed_ups}
    finally:
        shared.destroy()
        if alone is not None:
            alone.destroy()
    entry["triad_gb_per_s"] = {"one_process": _triad_bandwidth(comm, False), "all_at_once": _triad_bandwidth(comm, True)}
    return entry


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--unknowns", type=float, default=1e6, help="field size (default 1e6)")
    parser.add_argument("--repeats", type=int, default=5, help="timed pairs per part after a warm-up (default 5)")
    parser.add_argument("--out", type=Path, default=Path("results"), help="folder of bench_parts_<ranks>.json")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f"--repeats {args.repeats} must be >= 1")
    if not 1e2 <= args.unknowns <= 1e7:
        parser.error(f"--unknowns {args.unknowns:g} must lie in [1e2, 1e7]")
    result = measure(args.unknowns, args.repeats)
    if io.is_root():
        print(f"N = {result['unknowns']}, {result['ranks']} rank(s); seconds (median [min-max]) alone"
              + (" / all ranks, speed-up pair by pair" if result["ranks"] > 1 else "") + ":", flush=True)
        show = lambda t: f"{t['median']:.3g} [{t['min']:.3g}-{t['max']:.3g}]"
        for name, part in result["parts"].items():
            line = f"  {name:14s} {show(part['alone'])}"
            if "together" in part:
                line += f" / {show(part['together'])}, speed-up {part['speed_up']['median']:.2f} " \
                        f"[{part['speed_up']['min']:.2f}-{part['speed_up']['max']:.2f}]"
            print(line, flush=True)
        triad = result["triad_gb_per_s"]
        print(f"  triad          {triad['one_process']:.1f} GB/s in one process, {triad['all_at_once']:.1f} GB/s in "
              f"all at once", flush=True)
    save(args.out, f"bench_parts_{result['ranks']}", result, {})
    return result


if __name__ == "__main__":
    main()
