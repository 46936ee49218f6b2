"""FFCx's just-in-time cache, and what to do when a compilation was interrupted.

FFCx (0.5) claims a cache entry by creating `MODULE.c` exclusively, compiles it to
`MODULE.*.so` and marks it complete by creating `MODULE.c.cached`. A process killed in
between leaves `MODULE.c` without `MODULE.c.cached`: every later compilation of the same
forms waits `timeout` seconds (10 by default) for the mark and raises TimeoutError (an
OSError), on every run, until the file is removed. `retrying` removes such a stale entry and
compiles once more; an entry that is still being written to may belong to a compilation in
progress elsewhere, and is only named in the error.

The cache folder is dolfinx's JIT option `cache_dir`, by default `$XDG_CACHE_HOME/fenics`
(`~/.cache/fenics`).
"""
from __future__ import annotations

import logging
import re
import time
from pathlib import Path
from typing import Callable, TypeVar

from bifurcation.errors import EnvironmentFault

__all__ = ["stale_entry", "retrying", "STALE_AFTER_S"]

log = logging.getLogger(__name__)
T = TypeVar("T")

# FFCx's message, as raised on the compiling rank, and as dolfinx's MPI wrapper re-raises it on
# every rank (a RuntimeError, where the other ranks only learn that the root failed).
_TIMEOUT = "JIT compilation timed out"
_MPI_FAILURE = "Failed just-in-time compilation"
_NAMED_FILE = re.compile(r"remove (\S+\.c)\)")
# An entry nobody has written to for this long is abandoned: a compilation in progress writes
# the C source, the object file and the library within seconds of each other.
STALE_AFTER_S = 60.0


def _is_jit_failure(error: BaseException) -> bool:
    return _TIMEOUT in str(error) or _MPI_FAILURE in str(error)


def stale_entry(error: BaseException) -> Path | None:
    """The `MODULE.c` of an unfinished cache entry that FFCx's timeout names, else None."""
    match = _NAMED_FILE.search(str(error))
    if match is None:
        return None
    source = Path(match.group(1))
    return source if source.exists() and not source.with_suffix(".c.cached").exists() else None


def _diagnose(source: Path) -> str | None:
    """Why source must not be removed here (None: it may be)."""
    files = list(source.parent.glob(source.stem + ".*"))
    age = time.time() - max(path.stat().st_mtime for path in files)
    if age < STALE_AFTER_S:
        return (f"the JIT cache entry {source} is unfinished and was written {age:.0f} s ago; if no other run is "
                f"compiling, remove {source} (an interrupted compilation left it) and run again")
    return None


def retrying(function: Callable[..., T], *args, comm=None, **kwargs) -> T:
    """function(*args, **kwargs); if it times out on a stale FFCx cache entry, remove the entry
    and call it once more. comm (an MPI communicator, or None in serial) makes the decision
    collective: rank 0, the rank dolfinx compiles on, decides for all."""
    try:
        return function(*args, **kwargs)
    except (OSError, RuntimeError) as error:
        if not _is_jit_failure(error):
            raise
        decision = _decide(error) if comm is None or comm.rank == 0 else None
        if comm is not None:
            decision = comm.bcast(decision, root=0)
        if decision == _OTHER:
            raise
        if decision != _RETRY:
            raise EnvironmentFault(decision) from error
    return function(*args, **kwargs)


_RETRY, _OTHER = "retry", "other"


def _decide(error: BaseException) -> str:
    """On the compiling rank: _RETRY (a stale entry was removed), _OTHER (not a timeout: a real
    compilation error, left as it is) or the one-line reason why nothing was removed."""
    if _TIMEOUT not in str(error):
        return _OTHER
    source = stale_entry(error)
    if source is None:
        return f"the JIT compilation timed out waiting for FFCx's cache ({str(error).splitlines()[0]})"
    reason = _diagnose(source)
    if reason is not None:
        return reason
    source.unlink(missing_ok=True)
    log.warning("removed %s, left unfinished by an interrupted JIT compilation; compiling again", source)
    return _RETRY
