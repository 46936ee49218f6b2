"""The same branch, to solver tolerance, on 1, 2 and 3 MPI ranks."""
import json
import sys

import numpy as np
import pytest

from conftest import ROOT, launch, run_env

MPIRUN = ["mpirun", "--allow-run-as-root", "--oversubscribe"]


def _fold(ranks: int, dim: int, cells: int) -> dict:
    command = [*MPIRUN, "-n", str(ranks), sys.executable, "-m", "studies.verify_bratu", "--fold-only",
               "--dim", str(dim), "--cells", str(cells)]
    done = launch(command, cwd=ROOT, env=run_env(), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout)


@pytest.mark.mpirun
@pytest.mark.parametrize("dim, cells", [(1, 300), (2, 12)])
def test_fold_is_the_same_on_1_2_3_ranks(dim, cells):
    runs = [_fold(ranks, dim, cells) for ranks in (1, 2, 3)]
    assert [run["ranks"] for run in runs] == [1, 2, 3]
    folds = np.array([run["fold_lambda"] for run in runs])
    means = np.array([run["fold_u_mean"] for run in runs])
    last = np.array([run["last"]["u_mean"] for run in runs])
    assert np.ptp(folds) < 1e-10 * folds[0]
    assert np.ptp(means) < 1e-6 * means[0]  # u_mean at the fold is flat in arclength only to first order
    assert np.ptp(last) < 1e-9 * abs(last[0])
    assert len({run["points"] for run in runs}) == 1


@pytest.mark.mpi
def test_distributed_branch_matches_each_rank_alone(comm, several_ranks):
    # The whole suite's communicator against COMM_SELF on every rank: same points, same fold.
    from mpi4py import MPI

    from bifurcation.continuation import ContinuationSettings, continuation
    from bifurcation.events import Fold
    from studies.bratu import bratu_problem

    settings = ContinuationSettings(step=0.2, max_steps=40)
    shared = continuation(bratu_problem(60, lam=1.0, comm=comm), "lambda", (0.5, 4.0), settings, events=[Fold()])
    alone = continuation(bratu_problem(60, lam=1.0, comm=MPI.COMM_SELF), "lambda", (0.5, 4.0), settings, events=[Fold()])
    same = (len(shared.points) == len(alone.points)
            and np.allclose(shared.values("lambda"), alone.values("lambda"), rtol=1e-10, atol=1e-12)
            and np.allclose(shared.values("u_mean"), alone.values("u_mean"), rtol=1e-9)
            and abs(shared.events[0].value - alone.events[0].value) < 1e-10)
    assert comm.allreduce(bool(same), op=MPI.LAND)


@pytest.mark.mpi
def test_distributed_fold_curve_matches_each_rank_alone(comm, several_ranks):
    # Transposed solves and second derivatives under MPI: the fold curve of Bratu with a source.
    from mpi4py import MPI

    from bifurcation.continuation import ContinuationSettings, continuation
    from bifurcation.events import Fold
    from bifurcation.fold_curve import fold_curve
    from studies.bratu import bratu_problem

    def curve(communicator):
        problem = bratu_problem(40, lam=1.0, mu=0.0, comm=communicator)
        fold = continuation(problem, "lambda", (0.5, 4.0), ContinuationSettings(step=0.2), events=[Fold()],
                            keep_event_states=True).events[0]
        return fold_curve(problem, fold, "mu", (0.0, 0.3), ContinuationSettings(step=0.1, prefix="bif_fold_"))

    shared, alone = curve(comm), curve(MPI.COMM_SELF)
    same = (shared.stop_reason == alone.stop_reason == "parameter bound"
            and abs(shared.values("lambda")[-1] - alone.values("lambda")[-1]) < 1e-10)
    assert comm.allreduce(bool(same), op=MPI.LAND)
