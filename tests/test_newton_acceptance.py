"""Newton's acceptance: converged on the step and the scaled residual, or accepted at a stall and counted.

The stall is made on purpose: the residual is assembled with noise of a known size added (1e-9
of the size of its terms, far above round-off and far below the step tolerance's square root),
so Newton's steps cannot shrink below what that noise moves the solution by.
"""
import json

import numpy as np
import pytest
from petsc4py import PETSc

from bifurcation.continuation import ContinuationSettings, continuation
from bifurcation.newton import Assembler
from studies.bratu import bratu_problem

NOISE = 1e-9  # relative to ||J||_inf (1 + ||u||_inf), the scaled residual's denominator


@pytest.fixture
def noisy_residual(monkeypatch):
    rng = np.random.default_rng(3)
    clean = Assembler.residual

    def noisy(self):
        clean(self)
        if not self.A.assembled:  # before the first Jacobian
            return
        scale = self.A.norm(PETSc.NormType.INFINITY) * (1.0 + self.problem.x.norm(PETSc.NormType.INFINITY))
        array = self.b.getArray()
        array += NOISE * scale * rng.standard_normal(array.shape)

    monkeypatch.setattr(Assembler, "residual", noisy)


def _branch(stream=None, **settings):
    settings = ContinuationSettings(step=0.2, max_steps=6, **settings)
    return continuation(bratu_problem(60, lam=0.5), "lambda", (0.5, 3.0), settings, stream=stream)


@pytest.mark.mpi
def test_a_clean_branch_converges_plainly_with_its_residual_below_the_tolerance(tmp_path):
    stream = tmp_path / "branch.jsonl"
    branch = _branch(stream)
    assert len(branch.points) == 7 and branch.counts["accepted_at_stall"] == 0
    assert all(point.newton_reason == "converged" for point in branch.points)
    residuals = np.array([point.newton_residual for point in branch.points])
    assert np.all(residuals < 1e-10)
    # what the stream says is what the points say
    records = [json.loads(line) for line in stream.read_text().splitlines()] if stream.exists() else []
    if records:
        points = [r for r in records if r["type"] == "point"]
        assert [p["newton_reason"] for p in points] == ["converged"] * 7
        assert records[-1]["counts"]["accepted_at_stall"] == 0


def test_points_accepted_at_a_stall_say_so_and_are_counted(noisy_residual):
    branch = _branch()
    stalled = [point for point in branch.points if point.newton_reason != "converged"]
    assert stalled and branch.counts["accepted_at_stall"] == len(stalled)
    assert all(point.newton_reason.startswith("stalled: ") for point in stalled)
    # the injected noise is what is left: a residual above the plain tolerance, near the noise
    residuals = np.array([point.newton_residual for point in stalled])
    assert np.all(residuals > 1e-10) and np.all(residuals < 1e-5)
    assert np.all(residuals > 0.1 * NOISE)


def test_a_stalled_step_is_not_accepted_where_the_residual_is_not_small(noisy_residual):
    # with a residual tolerance below the injected noise even a stall may not accept the point:
    # sqrt(1e-20) = 1e-10 < the noise 1e-9, so the corrector fails and the run says why
    from bifurcation.errors import ConvergenceError

    with pytest.raises(ConvergenceError, match="scaled residual"):
        _branch(newton_residual_tolerance=1e-20)


def _confirming_step(system, state, row, target):
    """(the Newton step at `state`, solved, relative to 1 + |state|; the scaled residual there)."""
    system.load(state)
    system.residual()
    system.jacobian()
    f = system.b.copy()
    f.scale(-1.0)
    step = system.solve(row, f, -system.G, target - system.dot(row, state))
    return system.norm(step) / (1.0 + system.norm(state)), system.scaled_residual()


@pytest.mark.mpi
def test_a_point_accepted_on_its_estimated_last_step_is_converged_to_the_step_tolerance():
    # a natural-parameter step of Bratu from lambda = 1 to 1.1, as a continuation's predictor
    # makes it: the steps contract quadratically (1e-1, 1e-4, 1e-9), so the fourth need not be
    # solved; solving it must confirm the bound
    from bifurcation.newton import LinearSystem, correct

    system = LinearSystem(bratu_problem(200, lam=1.0), "lambda")
    row = system.zero_state()
    row.p = 1.0
    start = correct(system, system.state(), row, 1.0)
    result = correct(system, start.state, row, 1.1)
    assert result.converged and result.estimated and result.reason == "converged"
    assert result.iterations == 3 and result.residual <= 1e-10
    step, residual = _confirming_step(system, result.state, row, 1.1)
    assert step <= 1e-10 and residual <= 1e-10
    system.destroy()


@pytest.mark.mpi
def test_estimating_the_last_step_saves_solves_and_moves_no_point(monkeypatch):
    import bifurcation.newton as newton

    estimated = _branch()
    monkeypatch.setattr(newton, "ESTIMATE_STEP_BOUND", 0.0)  # every step solved
    solved = _branch()
    assert len(estimated.points) == len(solved.points) == 7
    assert sum(p.newton_iterations for p in estimated.points) < sum(p.newton_iterations for p in solved.points)
    for a, b in zip(estimated.points, solved.points):
        assert a.parameters["lambda"] == pytest.approx(b.parameters["lambda"], abs=1e-10)
        assert a.functionals["u_mean"] == pytest.approx(b.functionals["u_mean"], abs=1e-10)
        assert a.step == b.step  # the step control sees the same Newton steps


class ScriptedSystem:
    """A bordered system whose Newton steps have scripted sizes (all in the parameter) and whose
    scaled residual before each solve is scripted too: what `correct` decides from them."""

    parameter = "p"

    def __init__(self, steps, residuals):
        from petsc4py import PETSc

        self.steps, self.residuals, self.solves = list(steps), list(residuals), 0
        self.b = PETSc.Vec().createSeq(1, comm=PETSc.COMM_SELF)
        self.G = np.zeros(0)

    def load(self, state):
        pass

    def residual(self):
        pass

    def jacobian(self):
        pass

    def scaled_residual(self):
        return self.residuals[self.solves]

    def dot(self, a, b):
        return a.p * b.p

    def norm(self, a):
        return abs(a.p)

    def solve(self, row, f, g, h=0.0):
        from bifurcation.newton import State

        size = self.steps[self.solves]
        self.solves += 1
        return State(self.b.duplicate(), np.zeros(0), size)


def _scripted(steps, residuals, **settings):
    from bifurcation.newton import State, correct

    system = ScriptedSystem(steps, residuals)
    start = State(system.b.duplicate(), np.zeros(0), 0.0)
    return correct(system, start, start, 0.0, **settings), system.solves


QUADRATIC = [1e-3, 1e-5, 5e-10, 1e-18]  # the third step is above the tolerance, its contraction far below


def test_a_quadratic_contraction_saves_the_confirming_solve():
    result, solves = _scripted(QUADRATIC, [1e-5, 1e-8, 1e-12, 1e-16])
    assert result.converged and result.estimated and result.iterations == solves == 3
    assert result.state.p == pytest.approx(sum(QUADRATIC[:3]), rel=1e-15)  # x_3 + dx_3, the step applied


@pytest.mark.parametrize("steps, solves, stalled", [
    ([1e-8, 3e-9, 9e-10, 2.7e-10, 8.1e-11], 3, True),  # 3.3 times per step: the stall test's, as before
    ([1e-8, 2e-9, 4e-10, 8e-11], 4, False),  # 5 times: solved until a step is below the tolerance
    # 6.6 times: the bound 5e-10 r / (1 - r) = 8.9e-11 would pass, the ratio is above ESTIMATE_RATIO
    ([2e-8, 3.3e-9, 5e-10, 7.5e-11], 4, False),
])
def test_a_slow_contraction_gives_no_estimate(steps, solves, stalled):
    result, solved = _scripted(steps, [1e-12] * len(steps))
    assert result.converged and not result.estimated
    assert solved == result.iterations == solves and result.stalled == stalled


def test_no_estimate_where_the_residual_is_above_its_tolerance_or_at_the_last_iteration():
    result, solves = _scripted(QUADRATIC, [1e-5, 1e-8, 1e-9, 1e-16])  # residual 1e-9 at x_3
    assert result.converged and not result.estimated and solves == 4
    result, solves = _scripted(QUADRATIC, [1e-5, 1e-8, 1e-12, 1e-16], max_iterations=3)
    assert not result.converged and solves == 3  # a corrector solving every step fails there too
    result, solves = _scripted(QUADRATIC, [1e-5, 1e-8, 1e-12, 1e-16], estimate=False)
    assert result.converged and not result.estimated and solves == 4


def test_no_estimate_from_a_step_above_the_bound_the_tangent_needs():
    from bifurcation.newton import ESTIMATE_STEP_BOUND

    steps = [1e-1, 3 * ESTIMATE_STEP_BOUND, 1e-14]  # contraction 3e-7, the bound 1e-14: only the size forbids
    result, solves = _scripted(steps, [1e-5, 1e-12, 1e-16])
    assert result.converged and not result.estimated and solves == 3
