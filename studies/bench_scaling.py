"""Benchmark: cost against size in 2D, direct against iterative, with fitted exponents.

The granular system (fig3, Gamma = 0.9) on P1 rectangles (width 0.6 length, 4 cells per
particle diameter along the length) at the homogeneous gas state f = 0.6, its field perturbed by
1e-3 (`_perturb`), for a range of field sizes N. At each size and for each strategy of the solver seam (`direct`: MUMPS on the whole
bordered matrix; `bordering`: GMRES + hypre BoomerAMG on J inside block elimination; `krylov`:
FGMRES on the whole bordered matrix, preconditioned by block elimination with BoomerAMG on J):

* a Newton iteration of the continuation's corrector: assembly of F and G, of J and its borders,
  and one bordered solve (factorisation included), as `newton.correct` does it;
* an eigen-solve of the stability analysis (nev = 6, warm-started as along a branch), its
  shift-and-invert through the same seam;
* the floor of a Newton iteration: one J assembly (J alone, none of its borders) plus one
  GMRES + BoomerAMG solve of J to the same relative tolerance (1e-10), on the same mesh; the ratio iteration / floor for each
  iterative strategy, the two timed in turn and the ratio taken pair by pair (the floor printed
  is the first strategy's).

Every time is the median of `--repeats` runs after one warm-up, with its spread (min-max); the
exponent a of t ~ N^a is a least-squares fit over the sizes. Run under `mpirun -n 2` for the
two-rank figures (times are the slowest rank's).

    python -m studies.bench_scaling                       # N ~ 1e4 .. 3e5
    python -m studies.bench_scaling --unknowns 1e4 1e5 1e6
    mpirun -n 2 python -m studies.bench_scaling --unknowns 1e5 1e6 --strategies bordering --repeats 1

Each size also prints its peak resident memory (largest rank, and the sum over ranks).
"""
from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

from bifurcation import io
from bifurcation.eigen import StabilitySettings, StabilitySolver
from bifurcation.linear_solvers import LinearSolverSettings
from bifurcation.newton import LinearSystem
from bifurcation.resources import blas_library
from forms.parameters import preset
from forms.spatial import Domain, spatial_model

FILLING, GAMMA = 0.6, 0.9
CELLS_PER_DIAMETER = 4
STRATEGIES = ("direct", "bordering", "krylov")


def rectangle(unknowns: float) -> Domain:
    """The P1 rectangle of about `unknowns` field dofs (crossed cells: 2 nx ny dofs, ny = 0.6 nx)."""
    cells = max(8, round(math.sqrt(unknowns / 1.2)))
    return Domain(dim=2, shape="rectangle", length=cells / CELLS_PER_DIAMETER, cells=cells, degree=1)


def half_disk(unknowns: float) -> Domain:
    """The P1 half-disk of about `unknowns` field dofs at the same cell size (gmsh's near-equilateral
    triangles: a vertex per two of them, `Domain.estimated_unknowns`)."""
    cell = 1.0 / CELLS_PER_DIAMETER
    triangles = 2 * unknowns
    diameter = math.sqrt(8 * triangles * math.sqrt(3) / 4 * cell**2 / math.pi)
    return Domain(dim=2, shape="half-disk", length=diameter, cells=max(8, round(diameter / cell)), degree=1)


def _seconds(call) -> float:
    """The wall time of one call (slowest rank)."""
    started = time.perf_counter()
    call()
    return MPI.COMM_WORLD.allreduce(time.perf_counter() - started, op=MPI.MAX)


def _summary(values) -> dict:
    return {"median": float(np.median(values)), "min": float(min(values)), "max": float(max(values))}


def _timed(call, repeats: int) -> dict:
    """{median, min, max} seconds of `repeats` calls after one warm-up (slowest rank)."""
    call()
    return _summary([_seconds(call) for _ in range(repeats)])


def _paired(call, baseline, repeats: int) -> tuple[dict, dict, dict]:
    """The timings of `call` and of `baseline` taken in turn (after a warm-up of each), and of their
    ratio pair by pair. Timings on a shared machine drift by more than the ratio's digits (the
    floor of one state: 0.40 to 0.63 s in runs a minute apart); a pair sees the same machine."""
    call()
    baseline()
    pairs = [(_seconds(call), _seconds(baseline)) for _ in range(repeats)]
    return (_summary([a for a, _ in pairs]), _summary([b for _, b in pairs]),
            _summary([a / b for a, b in pairs]))


def _newton_iteration(system: LinearSystem):
    row = system.zero_state()
    row.p = 1.0
    rhs = system.b.duplicate()

    def iteration():
        system.residual()
        system.jacobian()
        system.b.copy(rhs).scale(-1.0)
        system.solve(row, rhs, -system.G, 0.0).destroy()

    return iteration


def _floor(system: LinearSystem):
    """One J assembly and one GMRES + BoomerAMG solve with J (the continuation's J, bcs included)."""
    ksp = PETSc.KSP().create(system.problem.comm)
    ksp.setOptionsPrefix("bench_floor_")
    ksp.setType("gmres")
    ksp.getPC().setType("hypre")
    ksp.setTolerances(rtol=1e-10, max_it=1000)
    ksp.setOperators(system.A)
    rhs, x = system.b.duplicate(), system.b.duplicate()
    rhs.setRandom()
    iterations = []

    def floor():
        system.assembly.matrix()  # J alone: Assembler.jacobian() also assembles (or copies) the borders
        ksp.setOperators(system.A)
        ksp.solve(rhs, x)
        iterations.append(ksp.getIterationNumber())
        if ksp.getConvergedReason() < 0:
            raise RuntimeError(f"the floor's GMRES failed (reason {ksp.getConvergedReason()})")

    return floor, iterations, ksp


def _perturb(model, domain: Domain) -> None:
    """The homogeneous state plus 1e-3 cos(pi x/L) cos(pi y/W) in u: a Newton iteration's right-hand
    side is then a residual of that size, as in a corrector's first iterations. At the converged
    state it would be round-off, which no Krylov solve can reduce by its relative tolerance (GMRES
    then stalls for ~100 iterations at its round-off floor)."""
    u = model.problem.u
    u.interpolate(lambda x: float(u.x.array[0]) + 1e-3 * np.cos(np.pi * x[0] / domain.length)
                  * np.cos(np.pi * x[1] / domain.rect_width))
    u.x.scatter_forward()


def peak_memory() -> dict:
    """Peak resident memory in MB so far: the largest rank's and the sum over ranks (sizes run in
    increasing order, so each size's figure is its own peak)."""
    import resource

    mine = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kB on Linux
    comm = MPI.COMM_WORLD
    return {"rank_max_mb": comm.allreduce(mine, op=MPI.MAX), "total_mb": comm.allreduce(mine, op=MPI.SUM)}


def measure(unknowns: float, repeats: int, strategies=STRATEGIES, eigen: bool = True) -> dict:
    domain = rectangle(unknowns)
    model = spatial_model(preset("fig3"), domain, FILLING, GAMMA)
    _perturb(model, domain)
    entry = {"unknowns": model.problem.size(), "length": domain.length, "cells": domain.cells}
    for strategy in strategies:
        settings = LinearSolverSettings(strategy)
        system = LinearSystem(model.problem, "f", prefix=f"bench_{strategy}_", solver_settings=settings)
        floor, iterations, ksp = _floor(system)
        if strategy == "direct":
            entry["newton_direct"] = _timed(_newton_iteration(system), repeats)
            if set(strategies) == {"direct"}:  # no iterative strategy to pair the floor with
                entry["floor"] = _timed(floor, repeats)
        else:  # each iteration timed beside a floor, their ratio pair by pair
            entry[f"newton_{strategy}"], floor_times, ratio = _paired(_newton_iteration(system), floor, repeats)
            entry.setdefault("floor", floor_times)
            entry[f"{strategy}_over_floor"] = ratio
        if iterations:
            entry["floor_iterations"] = int(np.median(iterations))
        entry[f"fallbacks_{strategy}"] = system.counts.get("fallbacks", 0)
        ksp.destroy()
        system.destroy()
        if eigen:
            stability = StabilitySolver(model.problem, replace(
                StabilitySettings(nev=6, prefix=f"bench_eps_{strategy}_"), linear_solver=settings))
            counts = []
            entry[f"eigen_{strategy}"] = _timed(lambda: counts.append(stability.compute().n_unstable), repeats)
            entry[f"n_unstable_{strategy}"] = counts[-1]
            stability.destroy()
    entry["memory"] = peak_memory()
    return entry


def _timings(entry: dict) -> list[str]:
    """The keys of `entry` that hold a timing ({median, min, max}; the ratios to the floor are not)."""
    return [key for key, value in entry.items()
            if isinstance(value, dict) and "median" in value and not key.endswith("_over_floor")]


def exponent(sizes, times) -> float:
    """a of t ~ N^a by least squares in log-log."""
    return float(np.polyfit(np.log(sizes), np.log(times), 1)[0]) if len(sizes) > 1 else float("nan")


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--unknowns", type=float, nargs="+", default=[1e4, 3e4, 1e5, 3e5],
                        help="field sizes to measure (default 1e4 3e4 1e5 3e5)")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per figure after a warm-up (default 3)")
    parser.add_argument("--out", type=Path, default=Path("results"), help="folder of bench_scaling.json")
    parser.add_argument("--strategies", nargs="+", choices=STRATEGIES, default=list(STRATEGIES),
                        help="the seam's strategies to time (default all three; at 1e6 a factorisation may not fit)")
    parser.add_argument("--no-eigen", dest="eigen", action="store_false", help="skip the eigen-solves")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f"--repeats {args.repeats} must be >= 1")
    root = io.is_root()
    blas = blas_library()
    if root:
        print(f"BLAS: {blas or 'unknown'}", flush=True)
    entries = []
    for unknowns in sorted(args.unknowns):
        entry = measure(unknowns, args.repeats, args.strategies, args.eigen)
        entries.append(entry)
        if root:
            line = ", ".join(f"{key} {entry[key]['median']:.3g} s [{entry[key]['min']:.3g}-{entry[key]['max']:.3g}]"
                             for key in _timings(entry))
            ratios = ", ".join(f"{entry[f'{s}_over_floor']['median']:.2f} [{entry[f'{s}_over_floor']['min']:.2f}-"
                               f"{entry[f'{s}_over_floor']['max']:.2f}] ({s})" for s in args.strategies if s != "direct")
            memory = entry["memory"]
            print(f"N = {entry['unknowns']} (L = {entry['length']:g}, {MPI.COMM_WORLD.size} rank(s)): {line}; "
                  f"iteration/floor {ratios or '-'}, floor GMRES {entry['floor_iterations']} iterations, fallbacks "
                  f"{'/'.join(str(entry[f'fallbacks_{s}']) for s in args.strategies)}, unstable "
                  f"{'/'.join(str(entry.get(f'n_unstable_{s}', '-')) for s in args.strategies)}, peak memory "
                  f"{memory['rank_max_mb']:.0f} MB per rank, {memory['total_mb']:.0f} MB in all", flush=True)
    sizes = [e["unknowns"] for e in entries]
    fits = {key: exponent(sizes, [e[key]["median"] for e in entries]) for key in _timings(entries[0])}
    result = {"ranks": MPI.COMM_WORLD.size, "filling": FILLING, "gamma": GAMMA, "blas": blas, "sizes": entries,
              "exponents": fits}
    if root:
        print("fitted exponents a of t ~ N^a: " + ", ".join(f"{key} {value:.2f}" for key, value in fits.items()))
        args.out.mkdir(parents=True, exist_ok=True)
        path = args.out / f"bench_scaling_{MPI.COMM_WORLD.size}.json"
        path.write_text(json.dumps(result, indent=1))
        print(f"written: {path}")
    return result


if __name__ == "__main__":
    main()
