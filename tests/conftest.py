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
    for item in items:
        group = _shared(item, folder)
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))
