"""Output that is safe under MPI: rank 0 writes, every write is atomic, JSON is strict."""
from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path
from typing import Callable

__all__ = ["world", "under_mpi_launcher", "single_node_mpi", "is_root", "to_jsonable", "dumps", "write_atomic",
           "write_json", "SINGLE_NODE_MPI"]


# Set by the MPI launchers (Open MPI, MPICH/Hydra, PMIx) in every process they start.
_LAUNCHER_VARIABLES = ("OMPI_COMM_WORLD_RANK", "PMI_RANK", "PMIX_RANK")


def under_mpi_launcher() -> bool:
    """True in a process started by mpirun/mpiexec. Outside one, a process is a rank-0 singleton
    and needs no MPI: importing mpi4py.MPI alone takes about a quarter of a second."""
    return any(name in os.environ for name in _LAUNCHER_VARIABLES)


# Open MPI on one node: the shared-memory transport named, so that MPI_Init does not probe for
# network ones (UCX), and a process started without a launcher kept as its own singleton.
# MPI_Init took 0.07 s instead of 0.42 s with Debian 12's Open MPI 4.1, and 0.57 s instead of
# 1.68 s with Debian unstable's Open MPI 5; Debian 13's took 0.20 s either way.
SINGLE_NODE_MPI = {"OMPI_MCA_pml": "ob1", "OMPI_MCA_btl": "self,vader", "OMPI_MCA_osc": "^ucx",
                   "OMPI_MCA_ess_singleton_isolated": "1"}


def single_node_mpi(launched: bool = False) -> list[str]:
    """Set SINGLE_NODE_MPI as defaults in the environment (a value already there wins, which is how
    to choose others), before MPI is initialised: in a process no launcher started (a singleton is
    alone on its node by definition), or with `launched` where the caller knows every rank is on
    this node. Returns the names it set: none where MPI is already initialised (mpi4py.MPI
    imported), where they would change nothing."""
    if (under_mpi_launcher() and not launched) or "mpi4py.MPI" in sys.modules:
        return []
    added = [name for name in SINGLE_NODE_MPI if name not in os.environ]
    for name in added:
        os.environ[name] = SINGLE_NODE_MPI[name]
    return added


def world():
    """MPI.COMM_WORLD, or None where mpi4py is not installed (serial use)."""
    try:
        from mpi4py import MPI
    except ImportError:
        return None
    return MPI.COMM_WORLD


def is_root() -> bool:
    if not under_mpi_launcher():
        return True
    comm = world()
    return comm is None or comm.rank == 0


def to_jsonable(value):
    """Plain Python data from numpy scalars and arrays; NaN or infinity is an error, not a null."""
    if isinstance(value, dict):
        return {str(key): to_jsonable(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(item) for item in value]
    if hasattr(value, "tolist"):  # numpy arrays and scalars
        return to_jsonable(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"refusing to write a non-finite number ({value}) as a result")
    return value


def dumps(data, indent: int | None = None) -> str:
    return json.dumps(to_jsonable(data), indent=indent, allow_nan=False)


def write_atomic(path: Path | str, write: Callable[[Path], None]) -> Path:
    """Call write(temporary path) and move the result onto path, so readers never see half a file."""
    import tempfile  # here, not at the top: it costs the 0D commands 4 ms when they write nothing

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix)
    os.close(handle)
    try:
        write(Path(temporary))
        os.chmod(temporary, 0o644)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    return path


def write_json(path: Path | str, data) -> Path:
    """Write data as indented JSON, atomically."""
    text = dumps(data, indent=1) + "\n"
    return write_atomic(path, lambda temporary: temporary.write_text(text))
