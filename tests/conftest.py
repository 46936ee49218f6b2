import fcntl
import inspect
import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))  # tests/reference.py


@pytest.fixture
def comm():
    from mpi4py import MPI

    return MPI.COMM_WORLD


def run_env():
    """Environment for subprocesses: the installed console script next to this interpreter first."""
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}:{env.get('PATH', '')}"
    return env


def pytest_configure(config):
    config.addinivalue_line("markers", "xdist_group(name): run on one pytest-xdist worker (--dist loadgroup)")
    config.addinivalue_line("markers", "mpirun: starts mpirun; under pytest-xdist one such test runs at a time")


@pytest.fixture(autouse=True)
def _one_mpirun_at_a_time(request, tmp_path_factory):
    """Under pytest-xdist, a test marked `mpirun` holds a lock that the workers share. Open MPI polls
    while a rank waits, so two oversubscribed mpiruns at once on two cores spend their time spinning
    in each other's way (seen: a 3-rank run of 20 s of CPU took 5 min of wall time beside another)."""
    if request.node.get_closest_marker("mpirun") is None or not os.environ.get("PYTEST_XDIST_WORKER"):
        yield
        return
    with open(tmp_path_factory.getbasetemp().parent / "mpirun.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        yield


# The files whose tests take longest (in this order, --durations of the whole suite): handed out
# first, so that the last test a worker takes is a short one and neither waits long for the other.
LONGEST = ("test_spatial_mpi.py", "test_round_cluster.py", "hard/test_hard_spatial.py", "test_phase_separated.py",
           "test_checkpoint.py", "hard/test_hard_properties.py", "test_cli.py", "test_jit_cache.py", "test_jit.py")


def _shared(item, folder: Path):
    """The group of the first session- or module-scoped fixture defined in `folder` that the test
    uses (the fixture's name, or its file's), or None."""
    info = getattr(item, "_fixtureinfo", None)  # pytest's own record, in pytest 7 and 8
    definitions = [] if info is None else [d for defs in info.name2fixturedefs.values() for d in defs]
    fixtures = [d for d in definitions if d.scope in ("session", "module")]
    for fixture in sorted(fixtures, key=lambda d: d.scope != "session"):
        path = Path(inspect.getfile(fixture.func)).resolve()
        if folder == path.parent or folder in path.parents:
            return fixture.argname if fixture.scope == "session" else str(path.relative_to(folder))
    return None


@pytest.hookimpl(tryfirst=True)  # before pytest-xdist reads the groups
def pytest_collection_modifyitems(config, items):
    """Under `--dist loadgroup` (make test): the tests that share a session- or module-scoped
    fixture of this folder go to one worker, which builds it once; every other test goes alone to
    whichever worker is free."""
    if config.getoption("dist", "no") != "loadgroup":
        return
    folder = Path(__file__).resolve().parent
    rank = lambda item: next((i for i, name in enumerate(LONGEST) if item.nodeid.startswith(f"tests/{name}")), len(LONGEST))
    items.sort(key=rank)  # stable: the order within a file is kept
    # tests that start mpirun wait for each other (`_one_mpirun_at_a_time`): dealt out between the
    # others, so that a worker waiting for the lock is rare and short
    mpirun = [item for item in items if item.get_closest_marker("mpirun")]
    others = [item for item in items if not item.get_closest_marker("mpirun")]
    items[:] = [item for pair in zip(mpirun, others) for item in pair] + others[len(mpirun):] + mpirun[len(others):]
    for item in items:
        group = _shared(item, folder)
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))
