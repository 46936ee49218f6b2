"""Bordered solves where J is singular and the bordered matrix is not, against numpy on the same assembled matrix.

The problems (studies/neumann_bratu.py) have 201 to 2001 field dofs, well above the 64-dof
dense path; at lambda = 0 the field block J is the Neumann stiffness, exactly singular. Every
reference is `numpy.linalg.solve` of the bordered matrix built from J's entries and the border
vectors, gathered on every rank, so the assertions hold on every rank alike.
"""
import numpy as np
import pytest
from mpi4py import MPI

from bifurcation.continuation import ContinuationSettings, continuation
from bifurcation.newton import LinearSystem
from studies.bench_bordered import BlockElimination, Bordered
from studies.neumann_bratu import neumann_bratu_problem

CASES = [(200, 1, 1, 0.0), (200, 1, 1, 1.0), (1000, 1, 2, 0.0), (1000, 1, 2, 1.0), (20, 2, 1, 0.0)]


def _assembled(cells, dim=1, degree=1, lam=0.0, comm=MPI.COMM_WORLD):
    system = LinearSystem(neumann_bratu_problem(cells, dim, degree, comm, lam=lam), "lambda")
    system.residual()
    system.jacobian()
    return system, Bordered(system)


def _error(s: Bordered, u, y, expected) -> float:
    return float(np.linalg.norm(s.gather(u, y) - expected) / np.linalg.norm(expected))


@pytest.mark.mpi
@pytest.mark.parametrize("cells, dim, degree, lam", CASES)
def test_bordered_solve_against_a_dense_solve(cells, dim, degree, lam):
    system, s = _assembled(cells, dim, degree, lam)
    M, rhs = s.dense()
    assert M.shape[0] > 200
    out = system.solve(s.row, s.f, s.g[:-1], s.g[-1])
    # the dense solve's own error is ~ cond(M) * 1e-16, cond(M) up to 3e6 here
    assert _error(s, out.u, np.append(out.s, out.p), np.linalg.solve(M, rhs)) < 1e-9
    system.destroy()


@pytest.mark.mpi
@pytest.mark.parametrize("lam", [0.0, 1.0])
def test_solve_without_the_parameter_against_a_dense_solve(lam):
    # The sensitivity path: [J F_s; G_u G_s] in (u, s) alone, dp = 0.
    system, s = _assembled(300, lam=lam)
    M, rhs = s.dense()
    M, rhs = M[:-1, :-1], rhs[:-1]  # drop the parameter column and the arclength row
    out = system.solve(None, s.f, s.g[:-1], with_parameter=False)
    assert out.p == 0.0
    assert _error(s, out.u, out.s, np.linalg.solve(M, rhs)) < 1e-10
    system.destroy()


@pytest.mark.mpi
def test_transposed_solve_and_refactorisation_follow_new_values():
    # A second arclength row, then J at another state: each solve against its own dense matrix,
    # the transposed one too (fold curves use it for the left null vector).
    system, s = _assembled(250)
    first = system.solve(s.row, s.f, s.g[:-1], s.g[-1])
    M, rhs = s.dense()
    assert _error(s, first.u, np.append(first.s, first.p), np.linalg.solve(M, rhs)) < 1e-10
    system.problem.set_parameter("lambda", 2.0)
    system.problem.u.interpolate(lambda x: np.cos(np.pi * x[0]))
    system.jacobian()
    other = Bordered(system, seed=7)
    out = system.solve(other.row, other.f, other.g[:-1], other.g[-1])
    M, rhs = other.dense()
    assert _error(other, out.u, np.append(out.s, out.p), np.linalg.solve(M, rhs)) < 1e-10
    x, y = system.solver.solve(other.f, other.g, transpose=True)
    assert _error(other, x, y, np.linalg.solve(M.T, rhs)) < 1e-10
    system.destroy()


def test_block_elimination_loses_digits_where_the_whole_matrix_does_not():
    # The case the whole matrix is for: 100 cells, J exactly singular, bordered condition 4e3.
    # Block elimination on J's factorisation (the engine's former corrector solve) is off by
    # percents; the engine's solve agrees with numpy to round-off.
    system, s = _assembled(100, comm=MPI.COMM_SELF)
    M, rhs = s.dense()
    assert np.linalg.cond(M) < 1e4
    expected = np.linalg.solve(M, rhs)
    old = BlockElimination(s, refine=0)
    old.factor()
    x, y = old.solve(s.f, s.g)
    assert _error(s, x, y, expected) > 1e-2
    out = system.solve(s.row, s.f, s.g[:-1], s.g[-1])
    assert _error(s, out.u, np.append(out.s, out.p), expected) < 1e-13
    system.destroy()


@pytest.mark.mpi
def test_continuation_starts_on_a_singular_field_block():
    # The uniform branch u = mean, P = lambda exp(mean) from lambda = 0, where J is singular,
    # corrector and tangents through it: P along the branch against the exact value.
    problem = neumann_bratu_problem(400, lam=0.0, mean=0.5)
    branch = continuation(problem, "lambda", (0.0, 2.0), ContinuationSettings(step=0.2, max_steps=40))
    lam, P = branch.values("lambda"), branch.values("P")
    assert branch.stop_reason == "parameter bound" and lam[-1] == 2.0
    assert np.max(np.abs(P - lam * np.exp(0.5))) < 1e-12


@pytest.mark.mpi
def test_a_failed_factorisation_does_not_fail_the_next_ones():
    # a zero arclength row makes the bordered matrix singular and MUMPS's factorisation fail; the
    # next matrix, regular again, must be factorised and solved as if that had not happened (it
    # was not: every later solve failed, and a continuation stopped at the first singular matrix
    # its branch point location met)
    system, s = _assembled(250)
    zero = s.row.copy().scale(0.0)
    with pytest.raises(np.linalg.LinAlgError):
        system.solve(zero, s.f, s.g[:-1], s.g[-1])
    out = system.solve(s.row, s.f, s.g[:-1], s.g[-1])
    M, rhs = s.dense()
    assert _error(s, out.u, np.append(out.s, out.p), np.linalg.solve(M, rhs)) < 1e-10
    zero.destroy()
    system.destroy()
