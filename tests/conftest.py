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
