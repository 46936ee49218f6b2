import fcntl
import inspect
import os
import subprocess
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
    config.addinivalue_line("markers", "mpirun: launches several MPI ranks (`launch`); dealt out between the other tests")


# Under pytest-xdist every test holds the suite's lock shared (`pytest_runtest_protocol`), and a
# launch of several MPI ranks (`launch`) holds it exclusively while it runs. Open MPI's ranks poll
# while they wait, and each collective waits for the slowest rank: beside a busy worker on two
# cores, a 3-rank Bratu fold of 3 s took 27 s. Only the launch waits for the other worker, not the
# rest of its test (a serial reference run of the same command keeps both cores busy). A turnstile
# in front of the lock lets a waiting launch in before the other worker's next test.
_LOCKS: dict = {}


def _ranks(command) -> int:
    """The rank count of an `mpirun ... -n N ...` command (1 for any other)."""
    if not command or Path(str(command[0])).name not in ("mpirun", "mpiexec"):
        return 1
    for flag in ("-n", "-np"):
        if flag in command:
            return int(command[command.index(flag) + 1])
    return 1


def launch(command, **kwargs) -> subprocess.CompletedProcess:
    """subprocess.run(command, **kwargs), alone on the machine if it starts several MPI ranks."""
    if _ranks(command) < 2 or not _LOCKS:
        return subprocess.run(command, **kwargs)
    turnstile, lock = _LOCKS["turnstile"], _LOCKS["lock"]
    fcntl.flock(lock, fcntl.LOCK_UN)  # first: a test that waits below must hold no lock, or two launches deadlock
    fcntl.flock(turnstile, fcntl.LOCK_EX)
    fcntl.flock(lock, fcntl.LOCK_EX)
    try:
        return subprocess.run(command, **kwargs)
    finally:
        fcntl.flock(lock, fcntl.LOCK_SH)
        fcntl.flock(turnstile, fcntl.LOCK_UN)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """Under pytest-xdist, each test holds the suite's lock shared (see `launch`)."""
    run = os.environ.get("PYTEST_XDIST_TESTRUNUID")
    if run is None:
        yield
        return
    folder = Path(tempfile.gettempdir())
    with open(folder / f"granular-bif-tests-{run}.turnstile", "a") as turnstile, \
            open(folder / f"granular-bif-tests-{run}.lock", "a") as lock:
        fcntl.flock(turnstile, fcntl.LOCK_EX)
        fcntl.flock(turnstile, fcntl.LOCK_UN)
        fcntl.flock(lock, fcntl.LOCK_SH)
        _LOCKS.update(turnstile=turnstile, lock=lock)
        try:
            yield
        finally:
            _LOCKS.clear()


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
    # a launch waits for the other worker's test to end: with the launching tests dealt out between
    # the others, that is seldom another launching test's serial part (one core busy)
    mpirun = [item for item in items if item.get_closest_marker("mpirun")]
    others = [item for item in items if not item.get_closest_marker("mpirun")]
    items[:] = [item for pair in zip(mpirun, others) for item in pair] + others[len(mpirun):] + mpirun[len(others):]
    for item in items:
        group = _shared(item, folder)
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))
