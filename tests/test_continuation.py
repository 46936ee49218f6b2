"""The engine's own contract: settings, streamed output, failure after the points are on disk, derivatives."""
import json

import numpy as np
import pytest
import ufl

from bifurcation.continuation import ContinuationSettings, continuation
from bifurcation.errors import ConvergenceError, InputError
from bifurcation.events import Fold
from bifurcation.newton import LinearSystem
from bifurcation.problem import diff_constant
from studies.bratu import bratu_problem


@pytest.mark.parametrize("bad", [dict(step=0.0), dict(step=2.0, max_step=1.0), dict(direction=0), dict(shrink=1.0),
                                 dict(max_steps=0), dict(event_tolerance=float("nan"))])
def test_bad_settings_are_input_errors(bad):
    with pytest.raises(InputError):
        ContinuationSettings(**bad)


def test_start_outside_the_range_is_an_input_error():
    with pytest.raises(InputError, match="outside the continuation range"):
        continuation(bratu_problem(10, lam=5.0), "lambda", (0.0, 4.0))
    with pytest.raises(InputError, match="unknown parameter"):
        continuation(bratu_problem(10), "mu", (0.0, 4.0))


def test_parameter_derivative_is_exact():
    # d/dlambda of the Bratu residual is -exp(u) v dx: assembled both ways at a non-trivial u.
    from dolfinx import fem
    import dolfinx.fem.petsc as fp

    problem = bratu_problem(30, lam=2.0)
    problem.u.interpolate(lambda x: np.sin(np.pi * x[0]))
    v = ufl.TestFunction(problem.u.function_space)
    by_engine = fp.assemble_vector(fem.form(diff_constant(problem.residual, problem.parameters["lambda"])))
    by_hand = fp.assemble_vector(fem.form(-ufl.exp(problem.u) * v * ufl.dx))
    by_engine.axpy(-1.0, by_hand)
    assert by_engine.norm() < 1e-15 * by_hand.norm()


def test_bordered_solve_against_a_dense_solve():
    # The dense path (13 dofs) against numpy on the bordered matrix built here; tests/test_bordered.py
    # checks the whole-matrix path on larger problems.
    problem = bratu_problem(12, lam=2.0)
    problem.u.interpolate(lambda x: x[0] * (1 - x[0]))
    system = LinearSystem(problem, "lambda")
    system.load(system.state())
    system.residual()
    system.jacobian()
    n = system.A.getSize()[0]
    J = system.A.getValues(range(n), range(n))
    B = system.cols[0].array.copy()
    row = system.state()
    row.u.array[:] = np.linspace(1, 2, row.u.array.size)
    row.p = 0.7
    f = system.b.copy()
    out = system.solve(row, f, np.zeros(0), 0.3)
    M = np.block([[J, B[:, None]], [system.weight * row.u.array[None, :], np.array([[row.p]])]])
    expected = np.linalg.solve(M, np.concatenate([f.array, [0.3]]))
    assert np.allclose(np.concatenate([out.u.array, [out.p]]), expected, rtol=1e-12, atol=1e-14)


def test_points_are_streamed_as_they_are_found(tmp_path):
    stream = tmp_path / "branch.jsonl"
    branch = continuation(bratu_problem(40, lam=1.0), "lambda", (0.5, 4.0), ContinuationSettings(step=0.2, max_steps=30),
                          events=[Fold()], stream=stream)
    records = [json.loads(line) for line in stream.read_text().splitlines()]
    points = [r for r in records if r["type"] == "point"]
    events = [r for r in records if r["type"] == "event"]
    assert [p["parameters"]["lambda"] for p in points] == list(branch.values("lambda"))
    assert [p["newton_iterations"] for p in points] == [p.newton_iterations for p in branch.points]
    assert all(p["step"] > 0 for p in points[1:]) and "u_mean" in points[0]["functionals"]
    assert [e["kind"] for e in events] == ["fold"] and events[0]["value"] == branch.events[0].value
    assert records[-1]["type"] == "end" and records[-1]["stop_reason"] == branch.stop_reason


def test_on_point_returning_false_stops_the_branch_past_its_fold(tmp_path):
    # Bratu's fold at lambda_c = 3.5138 (1D, exact): stopped at the first point whose tangent in
    # lambda has turned, the branch ends there, one point past the fold, and says why
    stream = tmp_path / "branch.jsonl"
    first_direction = []

    def past_the_fold(system, point, state):
        first_direction.append(np.sign(point.tangent_parameter))
        return False if first_direction[-1] != first_direction[0] else None

    settings = ContinuationSettings(step=0.2, max_steps=30)
    whole = continuation(bratu_problem(40, lam=1.0), "lambda", (0.5, 4.0), settings, events=[Fold()])
    stopped = continuation(bratu_problem(40, lam=1.0), "lambda", (0.5, 4.0), settings, events=[Fold()],
                           stream=stream, on_point=past_the_fold)
    turned = [i for i, p in enumerate(whole.points) if np.sign(p.tangent_parameter) != first_direction[0]]
    assert stopped.stop_reason == "on_point" and len(stopped.points) == turned[0] + 1 < len(whole.points)
    assert [e.kind for e in stopped.events] == ["fold"]
    assert stopped.events[0].value == pytest.approx(whole.events[0].value, abs=1e-12)
    assert json.loads(stream.read_text().splitlines()[-1])["stop_reason"] == "on_point"


def test_failure_below_the_minimum_step_keeps_the_streamed_points(tmp_path):
    # A step that may not shrink (min_step close to it) and a 4-iteration Newton cannot turn the
    # fold: the run must stop with ConvergenceError naming where, after the points before it are on disk.
    stream = tmp_path / "branch.jsonl"
    settings = ContinuationSettings(step=1.0, min_step=0.9, max_step=1.0, newton_max_iterations=4,
                                    newton_step_tolerance=1e-6)
    with pytest.raises(ConvergenceError, match=r"stopped at lambda = .* after \d+ points") as error:
        continuation(bratu_problem(40, lam=1.0), "lambda", (0.5, 4.0), settings, stream=stream)
    records = [json.loads(line) for line in stream.read_text().splitlines()]
    points = [r for r in records if r["type"] == "point"]
    assert len(points) >= 1 and records[-1] == {**records[-1], "type": "end", "stop_reason": "minimum step"}
    assert f"after {len(points)} points" in str(error.value)
    assert f"{points[-1]['parameters']['lambda']:.12g}" in str(error.value)


def test_petsc_options_under_the_prefix_replace_the_default_solver():
    from petsc4py import PETSc

    options = PETSc.Options()
    prefix = "bif_test_iterative_"
    options[f"{prefix}ksp_type"] = "gmres"
    options[f"{prefix}pc_type"] = "ilu"
    options[f"{prefix}ksp_rtol"] = 1e-13
    try:
        problem = bratu_problem(50, lam=1.0)
        system = LinearSystem(problem, "lambda", prefix=prefix)
        assert system.ksp.getType() == "gmres" and system.ksp.getPC().getType() == "ilu"
        system.destroy()
        settings = ContinuationSettings(step=0.2, prefix=prefix)
        iterative = continuation(problem, "lambda", (0.5, 4.0), settings, events=[Fold()]).events[0].value
    finally:
        for key in ("ksp_type", "pc_type", "ksp_rtol"):
            options.delValue(f"{prefix}{key}")
    direct = continuation(bratu_problem(50, lam=1.0), "lambda", (0.5, 4.0), ContinuationSettings(step=0.2),
                          events=[Fold()]).events[0].value
    assert abs(iterative - direct) < 1e-9


def test_crossing_event_is_the_regula_falsi_point_at_that_value_in_one_solve():
    # Crossing(c) solves for the point at lambda = c with the parameter fixed; the same test
    # function without `crossing` is located by regula falsi on the arclength: the same point
    from dataclasses import replace

    from bifurcation.events import Crossing

    values = (1.0, 2.5)
    direct = [Crossing(c, f"at_{c}") for c in values]
    falsi = [replace(test, kind=f"falsi_{c}", crossing=None) for test, c in zip(direct, values)]
    problem = bratu_problem(16)
    branch = continuation(problem, "lambda", (0.0, 3.0), ContinuationSettings(step=0.3, max_step=0.3),
                          events=[*direct, *falsi])
    for c in values:
        (one,), (other,) = branch.events_of(f"at_{c}"), branch.events_of(f"falsi_{c}")
        assert abs(one.value - c) < 1e-14 and one.iterations == 1 and other.iterations >= 2
        assert abs(one.record["functionals"]["u_mean"] - other.record["functionals"]["u_mean"]) < 1e-9
        assert abs(other.value - c) < 1e-10
