"""FFCx's just-in-time cache, and what to do when a compilation was interrupted.

FFCx (0.5) claims a cache entry by creating `MODULE.c` exclusively, compiles it to
`MODULE.*.so` and marks it complete by creating `MODULE.c.cached`. A process killed in
between leaves `MODULE.c` without `MODULE.c.cached`: every later compilation of the same
forms waits `timeout` seconds (10 by default) for the mark and raises TimeoutError (an
OSError), on every run, until the file is removed. `retrying` removes such a stale entry and
compiles once more; an entry written to recently may belong to a compilation in progress
elsewhere: it is waited for once more, then named in the error.

The cache folder is dolfinx's JIT option `cache_dir`, by default `$XDG_CACHE_HOME/fenics`
(`~/.cache/fenics`). `remember_loaded_modules` (installed when `bifurcation._compat` is imported)
keeps each module FFCx loads from it for the life of the process.
"""
from __future__ import annotations

import inspect
import logging
import re
import time
from pathlib import Path
from typing import Callable, TypeVar

from bifurcation.errors import EnvironmentFault

__all__ = ["stale_entry", "retrying", "remember_loaded_modules", "STALE_AFTER_S"]

log = logging.getLogger(__name__)
T = TypeVar("T")

# FFCx's message where it compiles; the other ranks of a collective compilation only learn
# from dolfinx's MPI wrapper that the root failed.
_TIMEOUT = "JIT compilation timed out"
_ROOT_FAILED = "Compilation failed on root node"
_NAMED_FILE = re.compile(r"remove (\S+\.c)\)")
# An entry nobody has written to for this long is abandoned: a compilation in progress writes
# the C source, the object file and the library within seconds of each other.
STALE_AFTER_S = 60.0


def _timed_out(error: BaseException) -> bool:
    return isinstance(error, (OSError, RuntimeError)) and (_TIMEOUT in str(error) or _ROOT_FAILED in str(error))


def stale_entry(error: BaseException) -> Path | None:
    """The `MODULE.c` of an unfinished cache entry that FFCx's timeout names, else None."""
    match = _NAMED_FILE.search(str(error))
    if match is None:
        return None
    source = Path(match.group(1))
    return source if source.exists() and not source.with_suffix(".c.cached").exists() else None


def _age(source: Path) -> float:
    """Seconds since anything of source's entry (MODULE.c, .o, .so) was written."""
    return time.time() - max(path.stat().st_mtime for path in source.parent.glob(source.stem + ".*"))


def retrying(function: Callable[..., T], *args, **kwargs) -> T:
    """function(*args, **kwargs), once more if it timed out waiting for an FFCx cache entry: after
    removing the entry if nobody has written to it for STALE_AFTER_S, or as it is (a compilation
    in progress elsewhere may finish meanwhile). A second timeout raises EnvironmentFault naming
    the file. Every rank decides alone, so that no rank waits for another on the way out."""
    for attempt in ("first", "last"):
        try:
            return function(*args, **kwargs)
        except (OSError, RuntimeError) as error:
            if not _timed_out(error):
                raise
            source = stale_entry(error)
            if attempt == "last":
                raise EnvironmentFault(_named(source, error)) from error
            if source is not None and _age(source) >= STALE_AFTER_S:
                source.unlink(missing_ok=True)
                log.warning("removed %s, left unfinished by an interrupted JIT compilation; compiling again", source)


def _named(source: Path | None, error: BaseException) -> str:
    if source is None:
        return f"the JIT compilation timed out twice ({str(error).splitlines()[0]})"
    return (f"the JIT cache entry {source} is unfinished and was written {_age(source):.0f} s ago; if no other run "
            f"is compiling, remove {source} (an interrupted compilation left it) and run again")


def remember_loaded_modules() -> None:
    """FFCx loads a cached form's module anew at every fem.form: a FileFinder over the whole cache
    folder, which lists it (some 2000 files after a test suite: 1.4 s of a 26 s test file). The
    module of one signature is the same library for the life of the process, so each is looked
    up once (after this process compiled it, once more). FFCx 0.5 to 0.11 keep that lookup in
    jit.get_cached_module(module_name, object_names, cache_dir, timeout); a release without it
    is left as it is."""
    try:
        from ffcx.codegeneration import jit
    except ImportError:
        return
    lookup = getattr(jit, "get_cached_module", None)
    if lookup is None or getattr(lookup, "remembers", False) \
            or list(inspect.signature(lookup).parameters)[:3] != ["module_name", "object_names", "cache_dir"]:
        return
    loaded = {}

    def get_cached_module(module_name, object_names, cache_dir, *args, **kwargs):
        key = (str(cache_dir), module_name, tuple(object_names))
        if key not in loaded:
            found = lookup(module_name, object_names, cache_dir, *args, **kwargs)
            if found[0] is None:  # a miss: this process compiles it (and loads it through another path)
                return found
            loaded[key] = found
        return loaded[key]

    get_cached_module.remembers = True
    jit.get_cached_module = get_cached_module
