import fcntl
import inspect
import os
import sys
import tempfile
from pathlib import Path

import pytest

from bifurcation.io import single_node_mpi

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))  # tests/reference.py

# The suite runs on one node: Open MPI's single-node settings (`bifurcation.io.SINGLE_NODE_MPI`)
# for every process, the ranks that mpirun starts included, set before anything initialises MPI.
# In each of the suite's ~150 processes MPI_Init takes 0.07 s instead of 0.42 s on Debian 12.
single_node_mpi(launched=True)


@pytest.fixture
def comm():
    from mpi4py import MPI

    return MPI.COMM_WORLD


@pytest.fixture
def several_ranks():
    """For a test that compares a result on all ranks with each rank's alone: on one rank both are
    the same computation, so such a test runs under mpirun only (make test-mpi)."""
    from mpi4py import MPI

    if MPI.COMM_WORLD.size == 1:
        pytest.skip("compares all ranks with one rank alone: meaningful under mpirun -n 2 (make test-mpi)")


def run_env():
    """Environment for subprocesses: the installed console script next to this interpreter first."""
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}:{env.get('PATH', '')}"
    return env


def pytest_configure(config):
    config.addinivalue_line("markers", "xdist_group(name): run on one pytest-xdist worker (--dist loadgroup)")
    config.addinivalue_line("markers", "mpirun: starts mpirun; under pytest-xdist such a test runs alone")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """Under pytest-xdist, a test marked `mpirun` runs alone: its setup, call and teardown hold a lock
    that every other test takes shared. Open MPI's ranks poll while they wait, and each collective
    waits for the slowest rank: beside a busy worker on two cores, a 3-rank Bratu fold of 3 s took
    27 s. A turnstile in front of the shared lock lets a waiting mpirun test in before the other
    worker's next test."""
    run = os.environ.get("PYTEST_XDIST_TESTRUNUID")
    if run is None:
        yield
        return
    alone = item.get_closest_marker("mpirun") is not None
    folder = Path(tempfile.gettempdir())
    with open(folder / f"granular-bif-tests-{run}.turnstile", "a") as turnstile, \
            open(folder / f"granular-bif-tests-{run}.lock", "a") as lock:
        fcntl.flock(turnstile, fcntl.LOCK_EX)
        if not alone:
            fcntl.flock(turnstile, fcntl.LOCK_UN)
        fcntl.flock(lock, fcntl.LOCK_EX if alone else fcntl.LOCK_SH)
        yield


# The files whose tests take longest (in this order, --durations of the whole suite): handed out
# first, so that the last test a worker takes is a short one and neither waits long for the other.
LONGEST = ("test_spatial_mpi.py", "test_round_cluster.py", "hard/test_hard_spatial.py", "test_phase_separated.py",
           "test_checkpoint.py", "hard/test_hard_properties.py", "test_cli.py", "test_jit.py")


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
    # collection happens in the workers, where pytest-xdist has set the option dist to "no" and
    # says loadgroup in its own option (read dist alone, this hook did nothing: a module's shared
    # fixture was built on both workers)
    if not (config.getoption("dist", "no") == "loadgroup" or getattr(config.option, "loadgroup", False)):
        return
    folder = Path(__file__).resolve().parent
    rank = lambda item: next((i for i, name in enumerate(LONGEST) if item.nodeid.startswith(f"tests/{name}")), len(LONGEST))
    items.sort(key=rank)  # stable: the order within a file is kept
    # tests that start mpirun run alone (`pytest_runtest_protocol`): dealt out between the others,
    # so that neither worker waits at the lock for long
    mpirun = [item for item in items if item.get_closest_marker("mpirun")]
    others = [item for item in items if not item.get_closest_marker("mpirun")]
    items[:] = [item for pair in zip(mpirun, others) for item in pair] + others[len(mpirun):] + mpirun[len(others):]
    for item in items:
        group = _shared(item, folder)
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))
