"""The fused pass (`bifurcation.fused`) against the forms assembled one by one.

At each state, an Assembler that fuses and one that does not must hold the same F, border
columns, constraint rows, G and D: the granular model (P1 and P2, both continued parameters), a
Cahn-Hilliard problem with a chemical-potential unknown, and a Dirichlet Bratu problem (no scalar
unknown: the lifting of F and the zeroed Dirichlet rows of the parameter column).
"""
import numpy as np
import pytest
import ufl
from dolfinx import fem, mesh
from mpi4py import MPI
from petsc4py import PETSc

from bifurcation import _compat, newton
from bifurcation.errors import InputError
from bifurcation.newton import Assembler
from bifurcation.problem import BifurcationProblem
from cahn_hilliard import cahn_hilliard_square
from forms.parameters import preset
from forms.spatial import Domain, spatial_model
from studies.bench_scaling import _perturb
from studies.bratu import bratu_problem


def _granular(degree):
    domain = Domain(dim=2, shape="rectangle", length=6.0, cells=12, degree=degree)
    model = spatial_model(preset("fig3"), domain, 0.6, 0.9)
    _perturb(model, domain)
    return model.problem


def _dirichlet_bratu(lam=2.0, quadrature_degree=4):
    square = mesh.create_unit_square(MPI.COMM_WORLD, 10, 10)
    V = _compat.function_space(square, ("Lagrange", 2))
    u, v = fem.Function(V), ufl.TestFunction(V)
    u.interpolate(lambda x: 0.3 * np.sin(np.pi * x[0]) * np.sin(np.pi * x[1]))
    lam_c = fem.Constant(square, PETSc.ScalarType(lam))
    dx = ufl.dx(metadata={"quadrature_degree": quadrature_degree})
    F = (ufl.inner(ufl.grad(u), ufl.grad(v)) - lam_c * ufl.exp(u) * v) * dx
    square.topology.create_connectivity(1, 2)
    dofs = fem.locate_dofs_topological(V, 1, mesh.exterior_facet_indices(square.topology))
    # a nonzero boundary value, so that the residual's lifting and Dirichlet rows are exercised
    bc = fem.dirichletbc(PETSc.ScalarType(0.1), dofs, V)
    return BifurcationProblem(F, u, {"lambda": lam_c}, bcs=[bc])


CASES = {"granular P1, f": (lambda: _granular(1), "f"), "granular P2, gamma": (lambda: _granular(2), "gamma"),
         "Cahn-Hilliard": (lambda: cahn_hilliard_square(8, 0.1, 0.1), "m"),
         "Dirichlet Bratu": (_dirichlet_bratu, "lambda")}


def _relative(a: PETSc.Vec, b: PETSc.Vec) -> float:
    return (a - b).norm() / max(b.norm(), 1e-300)


def _assert_same(fused: Assembler, plain: Assembler):
    assert _relative(fused.b, plain.b) < 1e-13
    for a, b in zip(fused.cols + fused.G_u, plain.cols + plain.G_u):
        assert _relative(a, b) < 1e-13
    assert np.allclose(fused.G, plain.G, rtol=1e-12, atol=1e-15)
    assert np.allclose(fused.D, plain.D, rtol=1e-12, atol=1e-15)


@pytest.mark.mpi
@pytest.mark.parametrize("case", CASES)
def test_the_fused_pass_gives_every_form_of_a_newton_iteration(case):
    build, parameter = CASES[case]
    problem = build()
    fused, plain = Assembler(problem, parameter, fused=True), Assembler(problem, parameter, fused=False)
    for assembler in (fused, plain):
        assembler.residual()
        assembler.jacobian()
    assert fused.fused is not None and plain.fused is None
    assert fused.fused.passes == 1  # J's borders came from the residual's pass
    assert max(col.norm() for col in plain.cols) > 0 and plain.b.norm() > 0  # nothing compared is trivially zero
    _assert_same(fused, plain)
    fused.destroy()
    plain.destroy()


def _change_the_field(problem):
    problem.u.x.array[:] *= 1.01  # every rank's copy (owned and ghost entries) alike


def _change_a_constant_that_is_no_unknown(problem):
    known = {id(c) for c in (*problem.parameters.values(), *problem.scalars.values())}
    constant = next(c for c in problem.residual.constants() if id(c) not in known)  # a closure's coefficient
    constant.value = 1.01 * np.asarray(constant.value)


CHANGES = {"field": _change_the_field, "lnP": lambda problem: problem.set_scalars([0.1]),
           "gamma (not continued)": lambda problem: problem.set_parameter("gamma", 0.95),
           "f (continued)": lambda problem: problem.set_parameter("f", 0.62),
           "a closure constant": _change_a_constant_that_is_no_unknown}


@pytest.mark.mpi
@pytest.mark.parametrize("change", CHANGES)
def test_a_state_changed_between_residual_and_jacobian_is_assembled_again(change):
    problem = _granular(1)
    fused, plain = Assembler(problem, "f", fused=True), Assembler(problem, "f", fused=False)
    fused.residual()
    CHANGES[change](problem)
    fused.jacobian()
    assert fused.fused.passes == 2
    plain.jacobian()
    for a, b in zip(fused.cols + fused.G_u, plain.cols + plain.G_u):
        assert _relative(a, b) < 1e-13
    assert np.allclose(fused.D, plain.D, rtol=1e-12, atol=1e-15)
    fused.destroy()
    plain.destroy()


def _interior_facet_problem():
    problem = _dirichlet_bratu()
    u, v = problem.u, problem.residual.arguments()[0]
    h = ufl.CellDiameter(u.function_space.mesh)
    jump = ufl.avg(h) * ufl.inner(ufl.jump(ufl.grad(u)), ufl.jump(ufl.grad(v))) * ufl.dS(metadata={"quadrature_degree": 2})
    return BifurcationProblem(problem.residual + jump, u, problem.parameters, bcs=problem.bcs)


@pytest.mark.mpi
@pytest.mark.parametrize("build, reason", [(lambda: bratu_problem(20, lam=1.0), "quadrature degree"),
                                           (_interior_facet_problem, "interior_facet")])
def test_forms_that_cannot_be_fused_exactly_are_assembled_one_by_one(build, reason, monkeypatch):
    problem = build()
    with pytest.raises(InputError, match=reason):
        Assembler(problem, "lambda", fused=True)
    monkeypatch.setattr(newton, "FUSED_FROM", 0)  # the default would fuse at any size
    assembler = Assembler(problem, "lambda")
    assert assembler.fused is None
    assembler.residual()
    assembler.jacobian()
    assert assembler.b.norm() > 0
    assembler.destroy()
