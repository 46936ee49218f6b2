"""Deflation on a problem whose solutions are known: 1D Bratu has two for lambda below its fold
lambda* = 3.5138 and none above it."""
import numpy as np
import pytest

from bifurcation.deflation import DeflationSettings, deflated_continuation, find_solutions
from bifurcation.errors import InputError
from bifurcation.events import functional_value
from bifurcation.newton import LinearSystem
from studies.bratu import LAMBDA_1D, bratu_problem
from test_bratu import exact_mean


@pytest.mark.mpi
def test_deflation_finds_both_solutions_from_one_guess_and_no_third():
    problem = bratu_problem(40, 1, degree=2, lam=2.0)  # the guess: u = 0
    system = LinearSystem(problem, "lambda")
    known = []
    found = find_solutions(system, [system.state()], known, DeflationSettings(max_searches=4))
    means = []
    for state in found:
        system.load(state)
        means.append(functional_value(system, "u_mean"))
    system.destroy()
    assert len(found) == 2  # a third search from the same guess, with both deflated, fails
    assert sorted(means) == pytest.approx([exact_mean(2.0, upper=False), exact_mean(2.0, upper=True)], rel=1e-6)


def test_deflated_continuation_counts_two_solutions_below_the_fold_and_none_beyond():
    values = [0.5, 1.0, 2.0, 3.0, 3.4, 3.7]
    branches = deflated_continuation(bratu_problem(40, 1, degree=2, lam=0.5), "lambda", values)
    counts = {value: sum(value in branch.values for branch in branches) for value in values}
    assert all(counts[value] == (2 if value < LAMBDA_1D else 0) for value in values), counts
    assert len(branches) == 2  # each solution continued along its own branch, none restarted
    for branch in branches:
        means = [record["functionals"]["u_mean"] for record in branch.records]
        upper = means[0] > 1.0
        expected = [exact_mean(value, upper) for value in branch.values]
        assert means == pytest.approx(expected, rel=1e-5)
        branch.destroy()


@pytest.mark.parametrize("setting", [{"power": 0.0}, {"shift": -1.0}, {"max_step": 0.0}, {"max_searches": 0}])
def test_bad_settings_are_named(setting):
    name = next(iter(setting))
    with pytest.raises(InputError, match=name):
        DeflationSettings(**setting)
