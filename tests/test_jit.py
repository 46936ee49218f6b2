"""The JIT cache: a first run compiles without compiler chatter on stderr, a second identical run
finds every form in the cache, and a compilation that was interrupted (its cache entry left
without FFCx's `.c.cached` mark) does not break later runs."""
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bifurcation import jit
from bifurcation.errors import EnvironmentFault
from conftest import run_env

BRANCH = ["homogeneous-branch", "--max-steps", "1", "--json"]


def _run(cache: Path, *args, config: Path | None = None):
    env = {**run_env(), "XDG_CACHE_HOME": str(cache)}  # dolfinx's cache: $XDG_CACHE_HOME/fenics
    if config is not None:
        env["XDG_CONFIG_HOME"] = str(config)
    return subprocess.run([str(Path(sys.executable).parent / "granular-bif"), *args],
                          capture_output=True, text=True, env=env, timeout=180)


def _short_timeout(folder: Path) -> Path:
    """A user configuration in which dolfinx's JIT waits 1 s for an unfinished cache entry, in place
    of FFCx's 10 s, under the file name of each dolfinx generation."""
    (folder / "dolfinx").mkdir(parents=True, exist_ok=True)
    for name in ("dolfinx_jit_parameters.json", "dolfinx_jit_options.json"):  # 0.5; 0.9 and later
        (folder / "dolfinx" / name).write_text(json.dumps({"timeout": 1}))
    return folder


def _timeout(source: Path) -> TimeoutError:  # FFCx 0.5's message, verbatim but for the file
    return TimeoutError("JIT compilation timed out, probably due to a failed previous compile.\n"
                        f"        Try cleaning cache (e.g. remove {source}) or increase timeout parameter.")


@pytest.fixture(scope="module")
def first_run(tmp_path_factory):
    """A run with an empty JIT cache (it compiles every form, some 10 s), shared by the tests below;
    (the cache folder, the finished process)."""
    cache = tmp_path_factory.mktemp("jit-cache")
    done = _run(cache, *BRANCH)
    assert done.returncode == 0, done.stderr
    return cache, done


def _cached(cache: Path) -> set[str]:
    return {path.name for path in cache.rglob("*") if path.is_file()}


def test_first_run_is_quiet_and_a_second_compiles_nothing(first_run):
    cache, first = first_run
    progress = first.stderr.strip().splitlines()  # no "running build_ext", no gcc command lines
    assert progress and all(line.startswith("granular-bif: homogeneous branch in f") for line in progress), progress
    after_first = _cached(cache)
    assert any(name.startswith("libffcx_forms_") for name in after_first)  # the cache is where we look
    second = _run(cache, *BRANCH)
    assert second.returncode == 0, second.stderr
    assert _cached(cache) - after_first == set()
    results = [json.loads(run.stdout) for run in (first, second)]
    for result in results:
        del result["timing"]
    assert results[0] == results[1]  # the same branch, to the last digit


def test_an_interrupted_entry_is_compiled_again(first_run, tmp_path):
    shutil.copytree(first_run[0], tmp_path / "cache")  # the shared cache stays whole
    cache = tmp_path / "cache"
    # What a compilation killed between claiming its entry and finishing it leaves behind.
    marks = sorted((cache / "fenics").glob("libffcx_forms_*.c.cached"))
    assert marks
    marks[0].unlink()
    source = marks[0].with_suffix("")
    past = time.time() - 2 * jit.STALE_AFTER_S
    for path in source.parent.glob(source.stem + ".*"):
        os.utime(path, (past, past))
    # compiles the entry again, quietly, after dolfinx's JIT has waited for it (1 s here)
    again = _run(cache, *BRANCH, "--quiet", config=_short_timeout(tmp_path / "config"))
    assert again.returncode == 0, again.stderr
    (line,) = again.stderr.strip().splitlines()  # one warning, saying what was done
    assert f"removed {source}" in line
    results = [json.loads(run.stdout) for run in (first_run[1], again)]
    for result in results:
        del result["timing"]
    assert results[0] == results[1]
    assert marks[0].exists()  # the entry is complete again


def test_an_entry_written_to_recently_is_waited_for_once_then_named_not_removed(tmp_path):
    source = tmp_path / "libffcx_forms_0123.c"
    source.write_text("")
    calls = []

    def compile_():
        calls.append(source.exists())
        raise _timeout(source)

    with pytest.raises(EnvironmentFault) as error:
        jit.retrying(compile_)
    assert f"remove {source}" in str(error.value) and len(str(error.value).splitlines()) == 1
    assert source.exists() and calls == [True, True]


def test_the_other_ranks_of_a_collective_compilation_retry_with_the_root():
    calls = []

    def compile_():  # what dolfinx's MPI wrapper raises on the ranks that did not compile
        calls.append(1)
        if len(calls) == 1:
            raise RuntimeError("Failed just-in-time compilation of form: Compilation failed on root node.")
        return "compiled"

    assert jit.retrying(compile_) == "compiled" and len(calls) == 2


def test_a_stale_entry_is_removed_and_the_compilation_retried_once(tmp_path):
    source = tmp_path / "libffcx_forms_0123.c"
    source.write_text("")
    past = time.time() - 2 * jit.STALE_AFTER_S
    os.utime(source, (past, past))
    calls = []

    def compile_():
        calls.append(source.exists())
        if source.exists():
            raise _timeout(source)
        return "compiled"

    assert jit.retrying(compile_) == "compiled" and calls == [True, False]


def test_other_errors_pass_through():
    def fails():
        raise RuntimeError("gcc: error: something else")

    with pytest.raises(RuntimeError, match="something else"):
        jit.retrying(fails)


def test_a_module_loaded_once_is_not_looked_up_in_the_cache_folder_again(monkeypatch):
    import importlib.machinery

    import numpy as np
    import ufl
    from ffcx.codegeneration import jit as ffcx_jit
    from mpi4py import MPI

    from bifurcation import _compat

    V = _compat.function_space(_compat.interval_mesh(MPI.COMM_SELF, 4, 1.0), ("Lagrange", 1))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    first = _compat.compile_form(ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx)
    _compat.compile_form(ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx)  # looked up, if the first compiled it
    finders = []  # FFCx's lookup builds a FileFinder over the cache folder, which lists it
    monkeypatch.setattr(importlib.machinery, "FileFinder", lambda *args: finders.append(args))
    again = _compat.compile_form(ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx)  # a new form, the same signature
    assert not finders and getattr(ffcx_jit.get_cached_module, "remembers", False)
    A, B = (_compat.assemble.assemble_matrix(form) for form in (first, again))
    for matrix in (A, B):
        matrix.assemble()
    assert np.array_equal(A.convert("dense").getDenseArray(), B.convert("dense").getDenseArray())
    assert A.norm() > 0
