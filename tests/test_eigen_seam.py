"""Shift-and-invert through the solver seam (bifurcation.eigen, bifurcation.linear_solvers): the
iterative strategies against the direct factorisation on the same states (eigenvalues, unstable
counts), and MUMPS's controls reaching their factorisations while nothing is left in the options
database."""
import functools
from dataclasses import replace

import numpy as np
import pytest
from petsc4py import PETSc

from bifurcation.eigen import StabilitySolver
from bifurcation.linear_solvers import LinearSolverSettings
from forms import phase_separated as ps
from forms.parameters import preset
from forms.reflection import two_front_state
from forms.spatial import Domain, spatial_model

GAMMA = 0.9


@functools.lru_cache(maxsize=None)
def _state(kind):
    """(model, state or None): the granular problem loaded at a state of each kind."""
    params = preset("fig3")
    if kind == "gas":  # homogeneous, past the bulk spinodal: several unstable modes, J indefinite
        return spatial_model(params, Domain(dim=1, length=50.0, cells=200), 0.85, GAMMA), None
    if kind == "gas-2d":
        return spatial_model(params, Domain(dim=2, shape="rectangle", length=20.0, cells=30), 0.85, GAMMA), None
    if kind == "cluster":  # stable one-front state, eps down to ~1e-17 in its core
        model, _, state = ps.cluster_state(params, 50.0, 0.8, GAMMA)
        return model, state
    model, state = two_front_state(params, 50.0, 0.8, GAMMA)  # one small unstable eigenvalue
    return model, state


def _spectrum(kind, strategy):
    model, _ = _state(kind)  # loaded at its state, which an eigen-analysis leaves as it is
    settings = replace(ps.STABILITY, linear_solver=LinearSolverSettings(strategy))
    solver = StabilitySolver(model.problem, settings)
    try:
        stability = solver.compute()
        return stability, dict(getattr(solver, "inner_counts", {}))
    finally:
        solver.destroy()


@pytest.mark.parametrize("kind, strategy", [
    ("gas-2d", "bordering"), ("gas-2d", "krylov"),
    ("two-front", "bordering"), ("two-front", "krylov"),
    pytest.param("gas", "bordering", marks=pytest.mark.mpi), ("gas", "krylov"), ("cluster", "bordering"),
    ("cluster", "krylov")])
def test_an_iterative_inner_solve_gives_the_direct_spectrum_and_count(kind, strategy):
    direct, _ = _spectrum(kind, "direct")
    iterative, counts = _spectrum(kind, strategy)
    assert counts["solve"] > 0  # the seam's solver did the inverse
    assert iterative.count == "window"  # no factorisation, so no inertia
    assert iterative.n_unstable == direct.n_unstable
    assert (direct.n_unstable > 0) == (kind != "cluster")  # only the one-front cluster is stable
    assert iterative.n_marginal == direct.n_marginal == 0
    scale = direct.window
    assert np.allclose(np.sort_complex(iterative.eigenvalues), np.sort_complex(direct.eigenvalues),
                       rtol=0, atol=1e-8 * scale)
    # the small eigenvalue of two fronts (their mass exchange) is resolved by both, with its sign
    if kind == "two-front":
        assert direct.n_unstable == 1
        assert abs(iterative.eigenvalues[0] - direct.eigenvalues[0]) < 1e-6 * abs(direct.eigenvalues[0])


def test_iterative_solves_on_a_stable_cluster_need_no_fallback():
    _, counts = _spectrum("cluster", "bordering")
    assert counts.get("fallbacks", 0) == 0


@pytest.mark.mpi
def test_mumps_controls_reach_the_factors_and_leave_no_option_behind():
    model, _ = _state("gas-2d")  # 2D: MUMPS, and a symmetric homogeneous state: the inertia's factor too
    options = PETSc.Options()
    before = dict(options.getAll())
    prefix = "bif_test_seam_eps_"
    solver = StabilitySolver(model.problem, replace(ps.STABILITY, prefix=prefix))
    try:
        stability = solver.compute()
        assert stability.count == "inertia"
        shift_invert = solver.eps.getST().getKSP().getPC().getFactorMatrix()
        assert shift_invert.getMumpsIcntl(10) == 2 and shift_invert.getMumpsIcntl(14) == 100
        inertia = solver._inertia_ksp.getPC().getFactorMatrix()
        assert inertia.getMumpsIcntl(24) == 1 and inertia.getMumpsIcntl(13) == 1
        assert dict(options.getAll()) == before
    finally:
        solver.destroy()
    # an option the user gives under the prefix wins over the default, and stays the user's
    options.setValue(f"{prefix}st_mat_mumps_icntl_10", 0)
    solver = StabilitySolver(model.problem, replace(ps.STABILITY, prefix=prefix))
    try:
        solver.compute()
        assert solver.eps.getST().getKSP().getPC().getFactorMatrix().getMumpsIcntl(10) == 0
        assert options.getInt(f"{prefix}st_mat_mumps_icntl_10") == 0
    finally:
        solver.destroy()
        options.delValue(f"{prefix}st_mat_mumps_icntl_10")


class _FailingSolves:
    """Every EPS the stability solver makes from now on fails its solve with a PETSc error on the
    next `failures` calls (as SLEPc 3.22's dense projected problem fails at a state within
    round-off of a branch point, leaving that EPS unusable), or with the SystemError that
    slepc4py 3.25 under Python 3.14 raises around such a failure."""

    def __init__(self, solver, monkeypatch, failures, wrapped=False):
        self.calls, self.failures = 0, failures
        real = type(solver)._new_eps
        counter = self

        class Flaky:
            def __init__(self, eps):
                self._eps = eps

            def __getattr__(self, name):
                return getattr(self._eps, name)

            def solve(self):
                counter.calls += 1
                if counter.calls <= counter.failures:
                    if not wrapped:
                        raise PETSc.Error(76)
                    try:
                        raise PETSc.Error(76)
                    except PETSc.Error:
                        raise SystemError("<method 'solve' of 'slepc4py.SLEPc.EPS' objects> returned a result "
                                          "with an exception set")
                return self._eps.solve()

        monkeypatch.setattr(type(solver), "_new_eps", lambda self: Flaky(real(self)))
        solver.eps = Flaky(solver.eps)  # the one in use fails too


@pytest.mark.parametrize("strategy, wrapped", [pytest.param("direct", False, marks=pytest.mark.mpi), ("krylov", False),
                                               ("direct", True)])
def test_a_failed_eigen_solve_is_tried_once_more_on_a_new_eps_and_gives_the_same_spectrum(monkeypatch, strategy,
                                                                                          wrapped):
    from bifurcation.errors import ConvergenceError

    model, _ = _state("gas")
    settings = replace(ps.STABILITY, linear_solver=LinearSolverSettings(strategy))
    solver = StabilitySolver(model.problem, settings)
    try:
        clean = solver.compute()
        failing = _FailingSolves(solver, monkeypatch, failures=1, wrapped=wrapped)
        again = solver.compute()  # the first solve fails, the retry succeeds
        assert failing.calls == 2
        assert again.n_unstable == clean.n_unstable
        assert np.allclose(again.eigenvalues, clean.eigenvalues, rtol=1e-8, atol=1e-10)
        # failing twice is reported, and the next state's solve works on a new EPS
        _FailingSolves(solver, monkeypatch, failures=2, wrapped=wrapped)
        with pytest.raises(ConvergenceError, match="failed twice \\(PETSc error 76\\)"):
            solver.compute()
        monkeypatch.undo()
        after = solver.compute()
        assert after.n_unstable == clean.n_unstable
        assert np.allclose(after.eigenvalues, clean.eigenvalues, rtol=1e-8, atol=1e-10)
    finally:
        solver.destroy()


@pytest.mark.mpi
def test_a_renewed_eps_keeps_the_window_widened_past_the_options_nev(monkeypatch):
    """With -<prefix>eps_nev 1 at the two-front state, whose eigenvalue nearest zero is its one small
    unstable one, the window widens (no inertia under krylov) until a stable eigenvalue is in it; a
    solve that fails then goes on, on its new EPS, with the widened window: one solve, not the
    widening again from the options' nev, which the new EPS reads too."""
    model, _ = _state("two-front")
    settings = replace(ps.STABILITY, linear_solver=LinearSolverSettings("krylov"))
    options = PETSc.Options()
    options[f"{settings.prefix}eps_nev"] = 1
    solver = StabilitySolver(model.problem, settings)
    try:
        clean = solver.compute()
        widened, solves = solver.nev, solver.counts["solves"]
        assert clean.n_unstable == 1 and widened > 1 and solves > 1
        failing = _FailingSolves(solver, monkeypatch, failures=1)
        again = solver.compute()
        assert failing.calls == 2 and solver.counts["solves"] == solves + 1
        assert solver.nev == widened
        assert again.n_unstable == clean.n_unstable
        assert np.allclose(again.eigenvalues, clean.eigenvalues, rtol=1e-8, atol=1e-10)
    finally:
        solver.destroy()
        options.delValue(f"{settings.prefix}eps_nev")
