"""Forms compile once: a second identical run finds every form in the JIT cache (issue 7)."""
import json
import subprocess
import sys
import time
from pathlib import Path

from conftest import run_env

COMMAND = ["homogeneous-branch", "--preset", "fig2", "--gamma", "0.9", "--start", "0.3", "--stop", "0.95", "--json"]


def _run(cache: Path, cwd: Path) -> tuple[float, dict]:
    # dolfinx (0.5 and 0.9) puts its FFCx cache in $XDG_CACHE_HOME/fenics.
    env = {**run_env(), "XDG_CACHE_HOME": str(cache)}
    started = time.perf_counter()
    done = subprocess.run([str(Path(sys.executable).parent / "granular-bif"), *COMMAND], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)
    seconds = time.perf_counter() - started
    assert done.returncode == 0, done.stderr[-2000:]
    return seconds, json.loads(done.stdout)


def _cached(cache: Path) -> set[str]:
    return {path.name for path in cache.rglob("*") if path.is_file()}


def test_second_run_compiles_nothing(tmp_path):
    cache = tmp_path / "cache"
    first_seconds, first = _run(cache, tmp_path)
    after_first = _cached(cache)
    assert any(name.startswith("libffcx_forms_") for name in after_first)  # the cache is where we look
    second_seconds, second = _run(cache, tmp_path)
    assert _cached(cache) - after_first == set()
    first.pop("timing"), second.pop("timing")
    assert second == first  # the same branch, to the last digit
    print(f"homogeneous-branch with an empty JIT cache {first_seconds:.2f} s, again {second_seconds:.2f} s")
