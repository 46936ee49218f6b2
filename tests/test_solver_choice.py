"""The direct and the iterative corrector give the same branches, branch points, folds and counts:
on an interval, and on a rectangle (2D, serial and under MPI) through the cluster branch's fold."""
import numpy as np
import pytest

from forms.branches import BranchesSettings, branches
from forms.parameters import preset
from forms.spatial import Domain

SOLVERS = ("direct", "iterative")


@pytest.fixture(scope="module")
def runs():
    domain = Domain(1, "interval", 50.0, None, 200, 1)
    settings = dict(f_start=0.78, f_stop=0.86, switch_low=0.6)
    return {solver: branches(preset("fig3"), domain, BranchesSettings(**settings, solver=solver)) for solver in SOLVERS}


@pytest.fixture(scope="module")
def rectangle_runs():
    # a 30 x 2 rectangle at one cell per diameter: the interval's branch points and stripe branch, on
    # a 2D mesh with 2D assembly and AMG; the switched branch is followed through its fold and back
    # up to f = 0.78
    from mpi4py import MPI

    domain = Domain(2, "rectangle", 30.0, 2.0, 30, 1)
    settings = dict(f_start=0.78, f_stop=0.86, switch_low=0.6, switch_stop=0.78)
    return {solver: branches(preset("fig3"), domain, BranchesSettings(**settings, solver=solver), comm=MPI.COMM_WORLD)
            for solver in SOLVERS}


def _assert_the_same(direct, iterative, branch_points: int):
    assert [bp.kind for bp in direct.branch_points] == [bp.kind for bp in iterative.branch_points]
    assert len(direct.branch_points) >= branch_points
    assert np.allclose([bp.f for bp in direct.branch_points], [bp.f for bp in iterative.branch_points], rtol=0, atol=1e-9)
    assert [p.n_unstable for p in direct.homogeneous] == [p.n_unstable for p in iterative.homogeneous]
    assert len(direct.folds) == len(iterative.folds) == 2  # the cluster branch through its fold, both halves
    assert np.allclose([fold.f for fold in direct.folds], [fold.f for fold in iterative.folds], rtol=0, atol=1e-9)
    assert np.allclose([fold.p for fold in direct.folds], [fold.p for fold in iterative.folds], rtol=1e-9)
    for a, b in zip(direct.followed, iterative.followed):  # the points lie where each run's steps put them
        assert [n for i, n in enumerate(a.record["n_unstable"]) if i == 0 or n != a.record["n_unstable"][i - 1]] == \
               [n for i, n in enumerate(b.record["n_unstable"]) if i == 0 or n != b.record["n_unstable"][i - 1]]


def _counts(result, key: str) -> int:
    return result.counts.get(key, 0) + sum(b.record["counts"].get(key, 0) for b in result.followed)


def test_the_same_branch_points_folds_and_counts(runs):
    _assert_the_same(runs["direct"], runs["iterative"], 3)


def test_past_the_bulk_spinodal_every_system_is_solved_by_fgmres(runs):
    # J is indefinite there: GMRES inside block elimination (bordering) broke down at 13 of these
    # systems, FGMRES on the whole bordered matrix with the exact elimination of its preconditioner
    # at none
    direct, iterative = runs["direct"], runs["iterative"]
    assert "fallbacks" not in direct.counts
    assert _counts(iterative, "krylov_iterations") > 0
    assert _counts(iterative, "fallbacks") == 0


def test_the_iterative_run_says_where_it_fell_back(runs):
    # FGMRES starved to 2 iterations (it needs about 7) fails at every system: each is solved
    # directly, counted in the run's counts, and the branch is the direct run's
    from petsc4py import PETSc

    options = PETSc.Options()
    options["bif_corrector_ksp_max_it"] = 2
    try:
        domain = Domain(1, "interval", 50.0, None, 200, 1)
        starved = branches(preset("fig3"), domain, BranchesSettings(f_start=0.78, f_stop=0.83, switch=False,
                                                                     solver="iterative"))
    finally:
        options.delValue("bif_corrector_ksp_max_it")
    direct = runs["direct"]
    assert starved.counts["fallbacks"] > 0
    found = [bp.f for bp in starved.branch_points]
    assert len(found) >= 2
    assert np.allclose(found, [bp.f for bp in direct.branch_points][: len(found)], rtol=0, atol=1e-9)


@pytest.mark.mpi
def test_on_a_rectangle_the_same_through_the_fold_with_every_system_solved_by_krylov(rectangle_runs):
    direct, iterative = rectangle_runs["direct"], rectangle_runs["iterative"]
    _assert_the_same(direct, iterative, 2)
    # the folds are the stripe's own: a state far from homogeneous, on the cluster branch
    assert all(fold.f < min(bp.f for bp in direct.branch_points) - 0.05 for fold in direct.folds)
    # every corrector system, the branch points' and the fold's included, was solved by FGMRES
    assert _counts(direct, "krylov_iterations") == 0 and _counts(iterative, "krylov_iterations") > 0
    assert _counts(iterative, "fallbacks") == 0
