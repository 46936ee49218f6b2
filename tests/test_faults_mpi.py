"""A NaN that only one rank sees: every rank stops together with status 3, none waits forever."""
import sys
import textwrap

import pytest

from conftest import ROOT, launch, run_env

# Rank 1's residual turns NaN from its 40th evaluation on (mid-branch); the other rank's stays finite.
SCRIPT = textwrap.dedent("""
    import sys
    from mpi4py import MPI
    from bifurcation import newton
    from bifurcation.cli import main

    calls = [0]
    residual = newton.LinearSystem.residual

    def poisoned(self):
        residual(self)
        calls[0] += 1
        if MPI.COMM_WORLD.rank == 1 and calls[0] >= 40:
            self.b.getArray()[0] = float("nan")

    newton.LinearSystem.residual = poisoned
    status = main(["homogeneous-branch", "--start", "0.3", "--stop", "0.95", "--step", "0.005", "--quiet",
                   "--out", sys.argv[1]])
    print(f"rank {MPI.COMM_WORLD.rank} exit {status}", flush=True)
    sys.exit(status)
""")


@pytest.mark.mpirun
def test_nan_on_one_rank_stops_both_with_status_3(tmp_path):
    command = ["mpirun", "--allow-run-as-root", "--oversubscribe", "-n", "2", sys.executable, "-c", SCRIPT, str(tmp_path)]
    done = launch(command, cwd=ROOT, env=run_env(), capture_output=True, text=True, timeout=120)
    assert "rank 0 exit 3" in done.stdout and "rank 1 exit 3" in done.stdout, (done.stdout, done.stderr[-2000:])
    errors = [line for line in done.stderr.splitlines() if line.startswith("granular-bif: error")]
    assert len(errors) == 1 and "stopped at f = " in errors[0]  # rank 0 says where, once
    stream = (tmp_path / "homogeneous-branch.jsonl").read_text().splitlines()
    assert sum('"type": "point"' in line for line in stream) > 5  # what was found is on disk
    assert (tmp_path / "checkpoint" / "checkpoint.json").exists()
