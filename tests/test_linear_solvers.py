"""The bordered-solver strategies against a dense numpy solve of the same matrix, and against each other.

Neumann Bratu with a mean constraint at lambda = 0 (studies/neumann_bratu.py): J is the Neumann
stiffness, exactly singular, the bordered matrix M regular. Every reference is
`numpy.linalg.solve` of M built from J's entries and the border vectors, gathered on every rank.
"""
from dataclasses import replace

import numpy as np
import pytest
from mpi4py import MPI
from petsc4py import PETSc

from bifurcation.continuation import ContinuationSettings, continuation
from bifurcation.errors import InputError
from bifurcation.events import Fold
from bifurcation.linear_solvers import KrylovSolver, LinearSolverSettings
from bifurcation.newton import LinearSystem
from studies.bench_bordered import Bordered
from test_bordered import _error
from studies.bratu import bratu_problem
from studies.neumann_bratu import neumann_bratu_problem

LAMBDA_C = 3.513830719125161  # 1D Bratu's fold, exact
# "reused": the direct strategy keeping its factorisation across factor calls (GMRES on the new M)
STRATEGIES = ["direct", "reused", "bordering", "krylov"]
# the iterative strategies refined to round-off: cond(M) ~ 1.6e4 here, so 1e-10 in the solution
# needs a backward error of ~1e-15
TIGHT = {"rtol": 2e-13, "max_refinements": 20}


def _settings(strategy: str, tight: bool = True) -> LinearSolverSettings:
    if strategy == "reused":
        return LinearSolverSettings("direct", reuse_factor=True)
    return LinearSolverSettings(strategy, **(TIGHT if tight and strategy != "direct" else {}))


def _assembled(strategy, cells=200, lam=0.0, prefix="bif_test_seam_"):
    system = LinearSystem(neumann_bratu_problem(cells, lam=lam), "lambda", prefix=prefix,
                          solver_settings=_settings(strategy))
    system.residual()
    system.jacobian()
    return system, Bordered(system)


@pytest.mark.mpi
@pytest.mark.parametrize("strategy", STRATEGIES)
def test_singular_field_block_against_a_dense_solve(strategy):
    system, s = _assembled(strategy)
    M, rhs = s.dense()
    n = M.shape[0] - s.k
    J = M[:n, :n]
    assert np.linalg.svd(J, compute_uv=False)[-1] < 1e-12 * np.linalg.norm(J, 2)  # J exactly singular
    assert np.linalg.cond(M) < 1e6
    out = system.solve(s.row, s.f, s.g[:-1], s.g[-1])
    assert _error(s, out.u, np.append(out.s, out.p), np.linalg.solve(M, rhs)) < 1e-10
    # the transposed solve (the fold curves' left null vectors)
    x, y = system.solver.solve(s.f, s.g, transpose=True)
    assert _error(s, x, y, np.linalg.solve(M.T, rhs)) < 1e-10
    system.destroy()


@pytest.mark.mpi
@pytest.mark.parametrize("strategy", STRATEGIES)
def test_transposed_and_plain_solves_alternate_and_survive_a_new_factorisation(strategy):
    # a transposed solve must leave the plain system as it was (petsc4py's Mat.transpose() without a
    # target transposes in place), and a new factorisation must rebuild the transposed one
    system, s = _assembled(strategy, cells=150, lam=1.0)
    M, rhs = s.dense()
    for _ in range(2):
        for transpose in (False, True, False):  # the first plain solve factorises
            if transpose:
                x, y = system.solver.solve(s.f, s.g, transpose=True)
                assert _error(s, x, y, np.linalg.solve(M.T, rhs)) < 1e-10
            else:
                out = system.solve(s.row, s.f, s.g[:-1], s.g[-1])
                assert _error(s, out.u, np.append(out.s, out.p), np.linalg.solve(M, rhs)) < 1e-10
        system.problem.set_parameter("lambda", 1.5)
        system.jacobian()
        s = Bordered(system)
        M, rhs = s.dense()
    if strategy == "reused":  # lambda = 1.5 solved on lambda = 1's factorisation
        assert system.counts["factorisations"] == 1 and system.counts["reused_solves"] == 3
    system.destroy()


@pytest.mark.mpi
@pytest.mark.parametrize("strategy", ["bordering", "krylov"])
def test_a_tangents_right_hand_side_is_refined_to_the_round_off_floor_and_no_further(strategy):
    """f = 0 and g = e_k, a tangent's right-hand side. Asked for a relative residual below round-off,
    the refinement stops at the residual's floor as it does for any f, rather than failing (at 1e6
    unknowns every such failure cost a factorisation). With f = 1e-20 beside that g and a loose inner
    solve, the floor measured against f alone would pass the first, unrefined solve."""
    def solved(f_scale, **settings):
        system = LinearSystem(neumann_bratu_problem(200), "lambda", prefix=f"bif_test_floor_{strategy}_",
                              solver_settings=LinearSolverSettings(strategy, **settings))
        system.residual()
        system.jacobian()
        s = Bordered(system)
        system.solve(s.row, s.f, s.g[:-1], s.g[-1])  # factorises with the borders
        f = s.f.copy()
        f.scale(f_scale)
        g = np.zeros(s.k)
        g[-1] = 1.0
        M, _ = s.dense()
        expected = np.linalg.solve(M, np.append(s.gather(f, np.zeros(0))[: M.shape[0] - s.k], g))
        x, y = system.solver.solve(f, g)
        error, fallbacks = _error(s, x, y, expected), system.counts.get("fallbacks", 0)
        system.destroy()
        return error, fallbacks

    assert solved(0.0, rtol=1e-20) == (pytest.approx(0.0, abs=1e-12), 0)  # no fallback to a factorisation
    assert solved(1e-20, inner_rtol=1e-4) == (pytest.approx(0.0, abs=1e-10), 0)


@pytest.mark.mpi
def test_the_refinements_border_products_are_accurate_on_uniform_fields():
    """On the homogeneous branch a tangent and the arclength row are uniform fields. A BLAS dot of 1e6
    such terms was off by 1e4 unit round-offs (u) here, above the refinement's floor for the border
    rows, 100 eps |c|_1 |x|_inf; the pairwise sums stay within a few u of the exact sum (math.fsum
    of the same products, rounded once each)."""
    import math

    from bifurcation.linear_solvers import _dots

    n = 10**6
    comm = MPI.COMM_WORLD
    x, c, drifting = (PETSc.Vec().createMPI((PETSc.DECIDE, n), comm=comm) for _ in range(3))
    start, end = x.getOwnershipRange()
    index = np.arange(start, end)
    x.getArray()[:] = 1.0
    c.getArray()[:] = 0.97 / n
    drifting.getArray()[:] = (1.0 + 1e-3 * np.sin(index)) / n  # a field that is not uniform
    unit = np.finfo(float).eps / 2
    found = _dots(x, [c, drifting])
    for value, row in zip(found, (c, drifting)):
        products = comm.allgather((row.getArray(readonly=True) * x.getArray(readonly=True)).tolist())
        exact = math.fsum(p for part in products for p in part)
        assert abs(value - exact) <= 20 * unit * exact
    for vec in (x, c, drifting):
        vec.destroy()


@pytest.mark.mpi
@pytest.mark.parametrize("strategy", ["reused", "bordering", "krylov"])
def test_regular_field_block_and_a_new_state(strategy):
    # lambda = 1 (J regular, indefinite), then J at another state with another row and
    # right-hand side: each solve against its own dense matrix
    system, s = _assembled(strategy, cells=150, lam=1.0)
    for seed, state in ((1, None), (7, lambda x: np.cos(np.pi * x[0]))):
        if state is not None:
            system.problem.set_parameter("lambda", 2.0)
            system.problem.u.interpolate(state)
            system.jacobian()
            s = Bordered(system, seed=seed)
        out = system.solve(s.row, s.f, s.g[:-1], s.g[-1])
        M, rhs = s.dense()
        assert _error(s, out.u, np.append(out.s, out.p), np.linalg.solve(M, rhs)) < 1e-10
    system.destroy()


@pytest.mark.mpi
def test_a_reused_factorisation_too_far_from_M_is_made_afresh():
    # lambda = 1 factorised, then M at lambda = 3.4 with another state: GMRES on the old factors
    # gives up (its rate cannot reach the fresh factorisation's residual in time), M is factorised
    # afresh inside the same solve, and the result is still M's dense solution
    system, s = _assembled("reused", cells=150, lam=1.0)
    system.solve(s.row, s.f, s.g[:-1], s.g[-1]).destroy()
    system.problem.set_parameter("lambda", 3.4)
    system.problem.u.interpolate(lambda x: 2.0 * np.sin(np.pi * x[0]) ** 2)
    system.jacobian()
    s = Bordered(system, seed=3)
    out = system.solve(s.row, s.f, s.g[:-1], s.g[-1])
    M, rhs = s.dense()
    assert _error(s, out.u, np.append(out.s, out.p), np.linalg.solve(M, rhs)) < 1e-10
    assert system.counts["factorisations"] == 2 and system.counts.get("reused_solves", 0) == 0
    system.destroy()


@pytest.mark.mpi
@pytest.mark.parametrize("strategy", STRATEGIES)
def test_the_options_database_is_left_as_it_was(strategy):
    before = dict(PETSc.Options().getAll())
    system, s = _assembled(strategy)
    system.solve(s.row, s.f, s.g[:-1], s.g[-1]).destroy()
    system.destroy()
    assert dict(PETSc.Options().getAll()) == before


@pytest.mark.mpi
def test_mumps_controls_are_set_on_the_factor_and_user_options_win():
    options = PETSc.Options()
    prefix = "bif_test_mumps_"
    system, s = _assembled("direct", prefix=prefix)
    system.solve(s.row, s.f, s.g[:-1], s.g[-1]).destroy()
    factor = system.ksp.getPC().getFactorMatrix()
    assert (factor.getMumpsIcntl(7), factor.getMumpsIcntl(14), factor.getMumpsCntl(1)) == (6, 100, 0.5)
    system.destroy()
    options[f"{prefix}mat_mumps_icntl_7"] = 0
    options[f"{prefix}mat_mumps_cntl_1"] = 0.1
    try:
        system, s = _assembled("direct", prefix=prefix)
        system.solve(s.row, s.f, s.g[:-1], s.g[-1]).destroy()
        factor = system.ksp.getPC().getFactorMatrix()
        assert (factor.getMumpsIcntl(7), factor.getMumpsCntl(1)) == (0, 0.1)
        assert factor.getMumpsInfog(7) == 0  # the ordering MUMPS actually used: AMD
        system.destroy()
    finally:
        for name in ("icntl_7", "cntl_1"):
            options.delValue(f"{prefix}mat_mumps_{name}")


def test_an_iterative_solver_that_cannot_converge_says_so():
    # three Krylov iterations and no refinement cannot reach the bordered tolerance: a LinAlgError
    # naming the KSP's reason, not an unconverged result
    system = LinearSystem(neumann_bratu_problem(300, comm=MPI.COMM_SELF), "lambda", prefix="bif_test_fail_",
                          solver_settings=LinearSolverSettings("bordering", max_iterations=3, max_refinements=0,
                                                               fallback=False))
    system.residual()
    system.jacobian()
    s = Bordered(system)
    with pytest.raises(np.linalg.LinAlgError, match="KSP reason -3"):
        system.solve(s.row, s.f, s.g[:-1], s.g[-1])
    system.destroy()


@pytest.mark.parametrize("strategy", ["bordering", "krylov"])
def test_a_failed_iterative_solve_falls_back_to_the_direct_one_and_counts_it(strategy):
    # a solver starved to one Krylov iteration (krylov's split converges in three here), with its
    # fallback: the exactly singular Neumann system is solved directly, to the dense solve's
    # accuracy, and the fallback is counted
    problem = neumann_bratu_problem(300, comm=MPI.COMM_SELF)
    system = LinearSystem(problem, "lambda", prefix=f"bif_test_fallback_{strategy}_",
                          solver_settings=LinearSolverSettings(strategy, max_iterations=1, max_refinements=0))
    system.residual()
    system.jacobian()
    s = Bordered(system)
    out = system.solve(s.row, s.f, s.g[:-1], s.g[-1])
    M, rhs = s.dense()
    assert _error(s, out.u, np.append(out.s, out.p), np.linalg.solve(M, rhs)) < 1e-10
    assert system.counts["fallbacks"] == 1
    system.destroy()


def _no_room_for_a_direct_factorisation(monkeypatch):
    import bifurcation.resources

    monkeypatch.setattr(bifurcation.resources, "memory_on_this_node", lambda n, nnz, comm: (2e12, 1e12))


def test_where_no_direct_factorisation_fits_a_failed_solve_is_done_again_with_gamg(monkeypatch):
    # the granular gas deep inside its spinodal (2D P1, f = 0.9): GMRES with BoomerAMG breaks down,
    # with GAMG it converges. The answer against a direct solve of the same bordered system
    from forms.parameters import preset
    from forms.spatial import Domain, spatial_model

    model = spatial_model(preset("fig3"), Domain(2, "rectangle", 30.0, None, 100, 1), 0.9, 0.9, comm=MPI.COMM_SELF)
    settings = LinearSolverSettings("bordering")
    reference = LinearSystem(model.problem, "f", prefix="bif_test_gamg_direct_")
    system = LinearSystem(model.problem, "f", prefix="bif_test_gamg_", solver_settings=settings)
    for each in (reference, system):
        each.residual()
        each.jacobian()
    s = Bordered(system)
    unaided = LinearSystem(model.problem, "f", prefix="bif_test_gamg_alone_",
                           solver_settings=replace(settings, fallback=False))
    unaided.residual()
    unaided.jacobian()
    with pytest.raises(np.linalg.LinAlgError, match="KSP reason"):
        unaided.solve(s.row, s.f, s.g[:-1], s.g[-1])
    _no_room_for_a_direct_factorisation(monkeypatch)
    out = system.solve(s.row, s.f, s.g[:-1], s.g[-1])
    exact = reference.solve(s.row, s.f, s.g[:-1], s.g[-1])
    assert system.counts["fallbacks"] == system.counts["fallbacks_gamg"] == 1
    difference = out.copy().axpy(-1.0, exact)
    assert system.norm(difference) < 1e-9 * system.norm(exact)
    for each in (reference, system, unaided):
        each.destroy()


def test_where_neither_fallback_can_help_the_error_names_both(monkeypatch):
    problem = neumann_bratu_problem(300, comm=MPI.COMM_SELF)
    system = LinearSystem(problem, "lambda", prefix="bif_test_both_fail_",
                          solver_settings=LinearSolverSettings("bordering", max_iterations=3, max_refinements=0))
    system.residual()
    system.jacobian()
    s = Bordered(system)
    _no_room_for_a_direct_factorisation(monkeypatch)
    with pytest.raises(np.linalg.LinAlgError, match="with GAMG: .*would need an estimated 2e\\+03 GB"):
        system.solve(s.row, s.f, s.g[:-1], s.g[-1])
    system.destroy()


def test_a_user_preconditioner_under_the_prefix_is_used():
    options = PETSc.Options()
    prefix = "bif_test_jacobi_"
    options[f"{prefix}pc_type"] = "jacobi"
    try:
        system, s = _assembled("bordering", cells=60, prefix=prefix)
        assert system.ksp.getPC().getType() == "jacobi"
        out = system.solve(s.row, s.f, s.g[:-1], s.g[-1])
        M, rhs = s.dense()
        assert _error(s, out.u, np.append(out.s, out.p), np.linalg.solve(M, rhs)) < 1e-10
        system.destroy()
    finally:
        options.delValue(f"{prefix}pc_type")


@pytest.mark.parametrize("bad", [{"strategy": "iterative"}, {"rtol": 0.0}, {"rtol": 2.0}, {"max_iterations": 0},
                                 {"preconditioner": "ilu"}, {"reuse_budget": -1}])
def test_bad_settings_name_the_setting(bad):
    name = next(iter(bad))
    with pytest.raises(InputError, match=name):
        LinearSolverSettings(**bad)


def test_every_strategy_finds_the_same_bratu_fold():
    # serial only: 70 s on two oversubscribed ranks
    folds, factorisations = {}, {}
    for strategy in STRATEGIES:
        settings = ContinuationSettings(step=0.2, linear_solver=_settings(strategy, tight=False))
        branch = continuation(bratu_problem(100, lam=1.0), "lambda", (0.5, 4.0), settings, events=[Fold()])
        folds[strategy] = branch.events_of("fold")[0].value
        # every Krylov iteration is reported at the point it led to: none with the direct strategy
        per_point = [point.krylov_iterations for point in branch.points]
        if strategy == "direct":
            assert not any(per_point) and "krylov_iterations" not in branch.counts
        elif strategy == "reused":
            assert sum(per_point) == branch.counts["krylov_iterations"] > 0
        else:
            assert all(n > 0 for n in per_point[1:])
            assert 0 < sum(per_point) <= branch.counts["krylov_iterations"]
        factorisations[strategy] = branch.counts.get("factorisations")
    assert abs(folds["direct"] - LAMBDA_C) < 2e-3  # P1 on 100 cells: h^2 error ~ 7e-4
    for strategy in ("reused", "bordering", "krylov"):
        assert abs(folds[strategy] - folds["direct"]) < 1e-9 * LAMBDA_C
    assert factorisations["reused"] < factorisations["direct"] / 2


@pytest.mark.mpi
@pytest.mark.parametrize("strategy", STRATEGIES)
def test_granular_state_next_to_its_first_branch_point_against_a_dense_solve(strategy):
    # The homogeneous granular gas on an interval 1e-3 below its first branch point (the analytic
    # finite-size spinodal): J is singular to within 2e-5 of its largest singular value there
    import math

    from forms.parameters import preset
    from forms.spatial import Domain, finite_size_spinodal, spatial_model

    params, L = preset("fig3"), 25.0
    f = finite_size_spinodal(params, math.pi / L) - 1e-3
    model = spatial_model(params, Domain(1, "interval", L, None, 100, 1), f)
    system = LinearSystem(model.problem, "f", prefix="bif_test_granular_", solver_settings=_settings(strategy))
    system.residual()
    system.jacobian()
    s = Bordered(system)
    M, rhs = s.dense()
    n = M.shape[0] - s.k
    singular = np.linalg.svd(M[:n, :n], compute_uv=False)
    assert singular[-1] < 1e-4 * singular[0]
    out = system.solve(s.row, s.f, s.g[:-1], s.g[-1])
    assert _error(s, out.u, np.append(out.s, out.p), np.linalg.solve(M, rhs)) < 1e-10
    system.destroy()


@pytest.mark.mpi
def test_krylov_applies_the_bordered_matrix_of_its_field_preconditioner_exactly():
    # With an exact field preconditioner (an LU of J) the block elimination is [J B; C^T D]^{-1}
    # itself, its Schur block being the preconditioner's own complement D - C^T J^{-1} B: FGMRES then
    # stops after one iteration, plain and transposed
    options = PETSc.Options()
    prefix = "bif_test_exact_split_"
    block = {"field_pc_type": "lu", "field_pc_factor_mat_solver_type": "mumps"}
    for key, value in block.items():
        options[prefix + key] = value
    try:
        system, s = _assembled("krylov", cells=150, lam=1.0, prefix=prefix)
        M, rhs = s.dense()
        out = system.solve(s.row, s.f, s.g[:-1], s.g[-1])
        assert _error(s, out.u, np.append(out.s, out.p), np.linalg.solve(M, rhs)) < 1e-10
        assert system.counts["krylov_iterations"] == 1
        x, y = system.solver.solve(s.f, s.g, transpose=True)
        assert _error(s, x, y, np.linalg.solve(M.T, rhs)) < 1e-10
        assert system.counts["krylov_iterations"] == 2
        system.destroy()
    finally:
        for key in block:
            options.delValue(prefix + key)


@pytest.mark.mpi
def test_krylov_with_no_border_solves_with_j_alone():
    # k = 0, as for the eigen seam's shift-and-invert on a problem without scalar unknowns
    system, s = _assembled("direct", cells=150, lam=1.0)
    M, rhs = s.dense()
    n = M.shape[0] - s.k
    counts, seconds = {"factor": 0, "solve": 0}, {"factor": 0.0, "solve": 0.0}
    solver = KrylovSolver(system.A, 0, "bif_test_no_border_", 1, counts, seconds, _settings("krylov"))
    solver.factor([], [], np.zeros((0, 0)))
    for transpose in (False, True):
        x, y = solver.solve(s.f, np.zeros(0), transpose=transpose)
        assert y.shape == (0,)
        J = M[:n, :n].T if transpose else M[:n, :n]
        assert _error(s, x, y, np.linalg.solve(J, rhs[:n])) < 1e-10
        x.destroy()
    assert counts["krylov_iterations"] > 0
    solver.destroy()
    system.destroy()


def test_a_hopeless_krylov_solve_is_given_up_early_and_a_slow_one_is_not():
    # the granular gas deep inside its spinodal (2D P1, f = 0.9): FGMRES with BoomerAMG makes no
    # headway; its rate from iteration 30 on would need more than twice max_it = 1000, so it stops
    # (with the plain test it ran all 1000) and says why. With GAMG it converges, in more than 30
    # iterations: a slow solve that gets there is not stopped
    from forms.parameters import preset
    from forms.spatial import Domain, spatial_model

    model = spatial_model(preset("fig3"), Domain(2, "rectangle", 30.0, None, 100, 1), 0.9, 0.9, comm=MPI.COMM_SELF)
    for preconditioner in ("hypre", "gamg"):
        system = LinearSystem(model.problem, "f", prefix=f"bif_test_rate_{preconditioner}_", solver_settings=
                              LinearSolverSettings("krylov", fallback=False, preconditioner=preconditioner))
        system.residual()
        system.jacobian()
        s = Bordered(system)
        if preconditioner == "hypre":
            with pytest.raises(np.linalg.LinAlgError, match="given up after .* out of reach of max_it = 1000"):
                system.solve(s.row, s.f, s.g[:-1], s.g[-1])
            assert 30 <= system.counts["krylov_iterations"] <= 100  # a tenth of max_it
        else:
            reference = LinearSystem(model.problem, "f", prefix="bif_test_rate_direct_")
            reference.residual()
            reference.jacobian()
            out = system.solve(s.row, s.f, s.g[:-1], s.g[-1])
            exact = reference.solve(s.row, s.f, s.g[:-1], s.g[-1])
            assert system.counts["krylov_iterations"] > 30
            difference = out.copy().axpy(-1.0, exact)
            assert system.norm(difference) < 1e-9 * system.norm(exact)
            reference.destroy()
        system.destroy()
