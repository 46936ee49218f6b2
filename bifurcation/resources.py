"""What a run will need, estimated before it starts, against what the machine has.

A spatial run whose mesh cannot fit in memory should be refused in a second with its estimate,
not die minutes later in the mesher or in a factorisation with `std::bad_alloc`. The estimate
is per unknown, proportional to the nonzeros of a Jacobian row: the matrices (J, the bordered
copy, the mass, the stability operators), their direct factors and the mesh all scale with it.
Measured on a P1 rectangle (7 nonzeros per row), a short `branches` run with its eigen-analysis:
peak resident memory 128 MB at 3,082 unknowns, 151 MB at 12,162 and 301 MB at 48,322, that is
about 3.5 kB per unknown beyond a fixed 120 MB (the interpreter, dolfinx, PETSc). A direct
factor in 2D fills like N log N, so the estimate grows with log N beyond that measured size;
it is meant to refuse what cannot possibly run, not to predict a peak to the megabyte.
"""
from __future__ import annotations

import math

from bifurcation.errors import InputError

__all__ = ["BASE_BYTES", "BYTES_PER_NONZERO", "estimated_bytes", "available_bytes", "memory_on_this_node",
           "check_memory", "blas_library", "ranks_here"]

BASE_BYTES = 120e6  # one rank's interpreter, dolfinx, PETSc and SLEPc, before any mesh
BYTES_PER_NONZERO = 500.0  # per nonzero of a Jacobian row, per unknown (3.5 kB / 7 nonzeros, measured)
MEASURED_UNKNOWNS = 5e4  # the largest measured run: fill beyond it grows like log N


def estimated_bytes(unknowns: float, nonzeros_per_row: float, ranks: int = 1) -> float:
    """Peak memory of a run with `unknowns` field dofs on `ranks` ranks, all of them together (bytes)."""
    fill = max(1.0, math.log(max(unknowns, 1.0)) / math.log(MEASURED_UNKNOWNS))
    return ranks * BASE_BYTES + BYTES_PER_NONZERO * nonzeros_per_row * unknowns * fill


def available_bytes() -> float | None:
    """The memory this machine can still give (MemAvailable of /proc/meminfo), or None if unknown."""
    try:
        with open("/proc/meminfo") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024.0
    except OSError:
        return None
    return None


BLAS_NAMES = ("libopenblas", "libblas.so", "libblis", "libmkl_rt")


def blas_library() -> str | None:
    """The file of the BLAS this process has loaded (from /proc/self/maps), or None if none is
    loaded or the system does not say. Every direct factorisation's speed depends on it: Debian's
    reference BLAS (`.../blas/libblas.so.3...`, what apt installs without recommends) factorised
    the D = 160 P2 quarter-disk's bordered matrix in 0.76 s, OpenBLAS in 0.26 s."""
    try:
        with open("/proc/self/maps") as maps:
            for line in maps:
                path = line.split(maxsplit=5)[-1].strip()
                if any(name in path.rsplit("/", 1)[-1] for name in BLAS_NAMES):
                    return path
    except OSError:
        return None
    return None


def ranks_here(comm) -> int:
    """The ranks of `comm` that share this node's memory."""
    if comm is None or comm.size == 1:
        return 1
    from mpi4py import MPI

    local = comm.Split_type(MPI.COMM_TYPE_SHARED)
    try:
        return local.size
    finally:
        local.Free()


def memory_on_this_node(unknowns: float, nonzeros_per_row: float, comm=None) -> tuple[float, float | None]:
    """(this node's share of the run's estimated peak memory, the bytes this node has available or
    None where unknown). The estimate is shared evenly by the ranks, and each node holds its ranks'
    part (every node is taken to be like this one)."""
    ranks = 1 if comm is None else comm.size
    need = estimated_bytes(unknowns, nonzeros_per_row, ranks)
    return need * ranks_here(comm) / ranks, available_bytes()


def check_memory(what: str, unknowns: float, nonzeros_per_row: float, comm=None, advice: str = "") -> float:
    """Refuse (InputError, one line) a run estimated to need more memory than this node has left;
    returns this node's share of the estimate in bytes."""
    here, have = memory_on_this_node(unknowns, nonzeros_per_row, comm)
    if have is not None and here > have:
        raise InputError(f"{what}: about {unknowns:.3g} unknowns need an estimated {here / 1e9:.3g} GB on this node, "
                         f"which has {have / 1e9:.3g} GB available{'; ' + advice if advice else ''}")
    return here
