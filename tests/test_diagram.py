"""Automatic bifurcation diagrams on Allen-Cahn with a mass constraint, whose structure is known.

    -eps^2 u'' + u^3 - u - mu = 0 on (0, 1),  u' = 0 at the ends,  mean(u) = m  (continued in m)

The homogeneous branch u = m, mu = m^3 - m turns unstable to cos(n pi x) where
1 - 3 m^2 = eps^2 (n pi)^2: with eps = 0.1 and m in [-0.7, 0], at n = 1, 2, 3 (n = 4 has none).
Each is a pitchfork. For odd n the reflection x -> 1 - x maps cos(n pi x) to its negative, so the
two halves are mirror images; for even n it maps the mode to itself and the two halves (one
layer of each phase in the middle, or at the walls) are two branches. A state with n layers has
n - 1 unstable eigenvalues under the mass constraint (one layer is stable; every further one
adds an independent coarsening mode).
"""
import json
import math

import numpy as np
import pytest
import ufl
from dolfinx import fem
from mpi4py import MPI
from petsc4py import PETSc

from bifurcation import _compat
from bifurcation.continuation import ContinuationSettings
from bifurcation.diagram import DiagramSettings, bifurcation_diagram, dof_symmetry, plot_diagram
from bifurcation.eigen import StabilitySettings
from bifurcation.errors import InputError
from bifurcation.problem import BifurcationProblem

EPS = 0.1
START = -0.7
BOUNDS = (-0.7, 0.7)


def analytic_branch_point(n: int) -> float:
    return -math.sqrt((1 - EPS ** 2 * (n * math.pi) ** 2) / 3)


def allen_cahn(cells: int):
    """The how-to's problem (docs/site/own-problem.md), with the profile's shape as observables."""
    domain = _compat.interval_mesh(MPI.COMM_WORLD, cells, 1.0)
    V = _compat.function_space(domain, ("Lagrange", 2))
    u, v, du = fem.Function(V), ufl.TestFunction(V), ufl.TrialFunction(V)
    m = fem.Constant(domain, PETSc.ScalarType(START))
    mu = fem.Constant(domain, PETSc.ScalarType(START ** 3 - START))
    u.x.array[:] = START
    comm = domain.comm
    n = V.dofmap.index_map.size_local
    x = V.tabulate_dof_coordinates()[:n, 0]
    order = np.argsort(np.concatenate(comm.allgather(x)), kind="stable")

    def shape():
        # the profile sorted by x on every rank: its layers (sign changes of u - m) and interior extrema
        values = np.concatenate(comm.allgather(u.x.array[:n]))[order] - float(m.value)
        signs = np.sign(values[np.abs(values) > 1e-12 * max(1.0, np.abs(values).max())])
        slopes = np.sign(np.diff(values))
        slopes = slopes[slopes != 0]
        return {"layers": float(np.count_nonzero(np.diff(signs))),
                "extrema": float(np.count_nonzero(np.diff(slopes))),
                "u_left": float(values[0])}

    problem = BifurcationProblem(
        residual=(EPS ** 2 * ufl.inner(ufl.grad(u), ufl.grad(v)) + (u ** 3 - u - mu) * v) * ufl.dx,
        u=u, parameters={"m": m}, scalars={"mu": mu}, constraints=[(u - m) * ufl.dx],
        functionals={"u2": u * u * ufl.dx}, mass=du * v * ufl.dx, observables=shape)
    mirror = dof_symmetry(problem, lambda points: np.column_stack([1.0 - points[:, 0], points[:, 1:]]))
    return problem, mirror


def settings(depth: int, **changes) -> DiagramSettings:
    return DiagramSettings(bounds=BOUNDS, depth=depth, max_points=120,
                           continuation=ContinuationSettings(step=0.02, max_step=0.05),
                           stability=StabilitySettings(nev=6), **changes)


@pytest.fixture(scope="module")
def diagram():
    """Depth 2 over m in [-0.7, 0.7]: the three modes at -m_n, their images at +m_n."""
    problem, mirror = allen_cahn(40)
    return bifurcation_diagram(problem, "m", settings(2), symmetries=[mirror])


def homogeneous_errors(diagram) -> dict:
    (root,) = [b for b in diagram.branches if b.parent is None]
    located = sorted(bp["value"] for bp in root.branch_points)
    exact = sorted(s * analytic_branch_point(n) for n in (1, 2, 3) for s in (1, -1))
    assert len(located) == 6
    return {round(e, 6): abs(v - e) for v, e in zip(located, exact)}


def test_branch_points_of_the_homogeneous_branch_converge_at_the_p2_rate(diagram):
    (root,) = [b for b in diagram.branches if b.parent is None]
    assert all(bp["kind"] == "pitchfork" for bp in root.branch_points)
    assert [(bp["n_unstable_before"], bp["n_unstable_after"]) for bp in root.branch_points] == \
        [(0, 1), (1, 2), (2, 3), (3, 2), (2, 1), (1, 0)]
    # u = m is exact in P2; the branch point sits at the discrete eigenvalue of the Neumann
    # Laplacian, whose P2 error falls as h^4: the errors on 10 and 20 cells give the rate, and
    # 40 cells (the diagram) continue it.
    coarse = {}
    for cells in (10, 20):
        problem, _ = allen_cahn(cells)
        coarse[cells] = homogeneous_errors(bifurcation_diagram(problem, "m", settings(0)))
    fine = homogeneous_errors(diagram)
    for key, error in fine.items():
        first, second = coarse[10][key], coarse[20][key]
        print(f"m_n = {key}: errors {first:.3e} {second:.3e} {error:.3e}")
        assert 3.5 < math.log2(first / second) < 4.5
        assert error < second / 16 * 1.5


def branches_at(diagram, n: int, side: int):
    (root,) = [b for b in diagram.branches if b.parent is None]
    (index,) = [i for i, bp in enumerate(root.branch_points)
                if abs(bp["value"] + side * analytic_branch_point(n)) < 1e-4]
    return [b for b in diagram.branches if b.parent == root.id and b.branch_point == index]


def test_pitchfork_halves_are_recorded_as_mirror_pairs_and_loops_as_duplicates(diagram):
    for n in (1, 2, 3):
        first, second = branches_at(diagram, n, -1)
        assert first.mirror_of is None and first.duplicate_of is None
        if n % 2:  # x -> 1 - x maps cos(n pi x) to -cos(n pi x): the halves are images
            assert second.mirror_of == first.id and second.symmetry == 0
        else:  # it maps cos(2 pi x) to itself: two branches, joined in one loop by u -> -u, m -> -m
            assert second.mirror_of is None and second.duplicate_of == first.id
        assert len(second.points) == settings(2).match_points
        # the branch runs through the pitchfork at +m_n onto its mirror image (n odd) or onto itself
        assert first.joins == first.id and first.symmetry == (0 if n % 2 else None)
        assert max(p["parameters"]["m"] for p in first.points) > -analytic_branch_point(n) - 1e-3
        for other in branches_at(diagram, n, 1):  # nothing new at +m_n
            assert (other.mirror_of, other.duplicate_of) in {(first.id, None), (None, first.id)}
    assert len(diagram.followed()) == 4
    assert diagram.stop_reason == "complete"


def test_switched_branches_have_the_shape_and_morse_index_of_their_mode(diagram):
    for n in (1, 2, 3):
        first, _ = branches_at(diagram, n, -1)
        shapes = {(p["observables"]["layers"], p["observables"]["extrema"]) for p in first.points}
        assert shapes == {(n, n - 1)}
        # away from the folds and pitchforks at |m| > 0.4 (where the branch is a small perturbation
        # of the homogeneous state), an n-layer state has n - 1 unstable eigenvalues, counted
        # exactly by inertia
        developed = [p for p in first.points if abs(p["parameters"]["m"]) <= 0.4]
        assert len(developed) >= 10
        assert {p["stability"]["count"] for p in developed} == {"inertia"}
        assert {p["stability"]["n_unstable"] for p in developed} == {n - 1}
        # the pitchfork is subcritical where m^2 > 1/5 (the sign of its normal form's cubic
        # coefficient, the same for every n): n = 1, 2 leave backwards and turn at a fold, n = 3
        # leaves forwards; every branch point on them is such a fold, recorded and not switched at
        m_n = analytic_branch_point(n)
        subcritical = m_n ** 2 > 0.2
        assert (first.points[1]["parameters"]["m"] < m_n) == subcritical
        assert all(bp["action"] == "fold" for bp in first.branch_points)
        assert bool(first.branch_points) == subcritical


def test_the_tree_is_json_and_plots(diagram):
    record = diagram.as_record()
    assert json.loads(json.dumps(record, allow_nan=False)) == record
    ids = {b["id"] for b in record["branches"]}
    assert all(b["parent"] in ids for b in record["branches"] if b["parent"] is not None)
    figure = plot_diagram(diagram, "u2")
    labels = [line.get_label() for line in figure.axes[0].get_lines() if not line.get_label().startswith("_")]
    assert len(labels) == len(diagram.followed())
    assert sum("mirror" in label for label in labels) == 2  # n = 1 and n = 3
    with pytest.raises(InputError, match="nothing"):
        plot_diagram(diagram, "nothing")


def test_budget_stops_new_branches_and_streams_each_branch(tmp_path):
    problem, mirror = allen_cahn(10)
    result = bifurcation_diagram(problem, "m", replace_bounds(settings(1, budget=1e-3)), symmetries=[mirror],
                                 folder=tmp_path)
    assert result.stop_reason == "budget spent"
    assert len(result.branches) == 1 and result.not_followed == [{"branch": 0, "branch_point": 0}]
    lines = (tmp_path / "branch-0.jsonl").read_text().splitlines()
    assert json.loads(lines[-1])["type"] == "end"
    assert json.loads((tmp_path / "diagram.json").read_text())["stop_reason"] == "budget spent"


def test_each_branch_streams_to_its_own_file(tmp_path):
    problem, mirror = allen_cahn(10)
    result = bifurcation_diagram(problem, "m", replace_bounds(settings(1)), symmetries=[mirror], folder=tmp_path)
    assert [b.stream for b in result.branches] == ["branch-0.jsonl", "branch-0.0.0.plus.jsonl",
                                                   "branch-0.0.0.minus.jsonl"]
    for branch in result.branches:
        records = [json.loads(line) for line in (tmp_path / branch.stream).read_text().splitlines()]
        points = [r for r in records if r["type"] == "point"]
        assert [p["parameters"]["m"] for p in points] == [p["parameters"]["m"] for p in branch.points]
        assert records[-1]["type"] == "end"
    assert json.loads((tmp_path / "diagram.json").read_text()) == json.loads(json.dumps(result.as_record()))


def replace_bounds(base: DiagramSettings, bounds=(-0.7, -0.5)) -> DiagramSettings:
    from dataclasses import replace

    return replace(base, bounds=bounds)


@pytest.mark.parametrize("change, name", [({"depth": -1}, "depth"), ({"bounds": (0.5, -0.5)}, "bounds"),
                                          ({"max_points": 1}, "max_points"), ({"budget": 0.0}, "budget"),
                                          ({"match_tolerance": 2.0}, "match_tolerance")])
def test_bad_settings_are_refused(change, name):
    arguments = {"bounds": BOUNDS, **change}
    with pytest.raises(InputError, match=name):
        DiagramSettings(**arguments)


@pytest.mark.mpi
def test_mirror_pair_on_any_number_of_ranks(comm):
    """The first pitchfork at depth 1, on 1 or 2 ranks: one half followed, the other its mirror."""
    problem, mirror = allen_cahn(20)
    result = bifurcation_diagram(problem, "m", replace_bounds(settings(1)), symmetries=[mirror])
    root, first, second = result.branches
    (bp,) = root.branch_points
    assert abs(bp["value"] - analytic_branch_point(1)) < 1e-5
    assert second.mirror_of == first.id and first.mirror_of is None
    assert {p["observables"]["layers"] for p in first.points} == {1}
    assert comm.allreduce(len(first.points), op=MPI.MAX) == comm.allreduce(len(first.points), op=MPI.MIN)
