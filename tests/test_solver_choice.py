"""The direct and the iterative corrector give the same branches, branch points, folds and counts."""
import numpy as np
import pytest

from forms.branches import BranchesSettings, branches
from forms.parameters import preset
from forms.spatial import Domain


@pytest.fixture(scope="module")
def runs():
    domain = Domain(1, "interval", 50.0, None, 200, 1)
    settings = dict(f_start=0.78, f_stop=0.86, switch_low=0.6)
    return {solver: branches(preset("fig3"), domain, BranchesSettings(**settings, solver=solver))
            for solver in ("direct", "iterative")}


def test_the_same_branch_points_folds_and_counts(runs):
    direct, iterative = runs["direct"], runs["iterative"]
    assert [bp.kind for bp in direct.branch_points] == [bp.kind for bp in iterative.branch_points]
    assert len(direct.branch_points) >= 3
    assert np.allclose([bp.f for bp in direct.branch_points], [bp.f for bp in iterative.branch_points], rtol=0, atol=1e-9)
    assert [p.n_unstable for p in direct.homogeneous] == [p.n_unstable for p in iterative.homogeneous]
    assert len(direct.folds) == len(iterative.folds) == 2  # the cluster branch through its fold, both halves
    assert np.allclose([fold.f for fold in direct.folds], [fold.f for fold in iterative.folds], rtol=0, atol=1e-9)
    assert np.allclose([fold.p for fold in direct.folds], [fold.p for fold in iterative.folds], rtol=1e-9)
    for a, b in zip(direct.followed, iterative.followed):  # the points lie where each run's steps put them
        assert [n for i, n in enumerate(a.record["n_unstable"]) if i == 0 or n != a.record["n_unstable"][i - 1]] == \
               [n for i, n in enumerate(b.record["n_unstable"]) if i == 0 or n != b.record["n_unstable"][i - 1]]


def test_the_iterative_run_says_where_it_fell_back(runs):
    # past the bulk spinodal J is indefinite and GMRES + BoomerAMG breaks down at some points: those
    # systems are solved directly, and counted
    direct, iterative = runs["direct"], runs["iterative"]
    assert "fallbacks" not in direct.counts
    assert iterative.counts.get("fallbacks", 0) + sum(b.record["counts"].get("fallbacks", 0)
                                                      for b in iterative.followed) > 0
