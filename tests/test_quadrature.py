"""The quadrature rule of the spatial forms (forms.spatial.default_quadrature_degree).

Two claims, each against something independent of the rule: on homogeneous states the rule
integrates the Jacobian and the mass exactly (the same matrices as a rule four degrees higher,
while one degree lower differs); on a phase-separated state, whose integrands are not
polynomials, the pressure still converges to the area rule's P* (forms.area_rule.binodal) at the
element's rate, and what the rule changes against one two degrees higher is a small fraction of
the discretisation error on every mesh.
"""

import numpy as np
import pytest

from bifurcation import _compat
from bifurcation.errors import InputError
from forms import phase_separated as ps
from forms.area_rule import binodal
from forms.parameters import preset
from forms.spatial import Domain, default_quadrature_degree, spatial_model

PARAMS = preset("fig3")
GAMMA = 0.9


def _matrices(domain: Domain, quadrature_degree=None):
    model = spatial_model(PARAMS, domain, 0.6, GAMMA, quadrature_degree=quadrature_degree)
    problem = model.problem
    out = []
    for form in (problem.jacobian, problem.bilinear("mass")):
        A = _compat.create_matrix(form)
        _compat.assemble.assemble_matrix(A, form, bcs=[])
        A.assemble()
        out.append(A)
    return model, out


# fields in which the matrices are compared: v^T A w does not depend on how the mesh is numbered
# or partitioned, which each new mesh may do differently under MPI. They vary from node to node
# (wavelengths below the cells' size), so that every entry's error shows, as in the matrices
FIELDS = (lambda x: np.sin(7.3 * x[0] + 11.1 * x[1]), lambda x: np.cos(5.1 * x[0] - 9.7 * x[1]),
          lambda x: np.sin(3.3 * x[0] * x[1] + 1.0))


def _values(model, A) -> np.ndarray:
    """v_i^T A v_j for the FIELDS interpolated on the model's space."""
    from dolfinx import fem

    V = model.problem.u.function_space
    functions = [fem.Function(V) for _ in FIELDS]  # kept: each Vec below views its Function's array
    for function, field in zip(functions, FIELDS):
        function.interpolate(field)
    vectors = [_compat.petsc_vector(function) for function in functions]
    work = vectors[0].duplicate()
    values = []
    for v in vectors:
        A.mult(v, work)
        values.extend(work.dot(w) for w in vectors)
    return np.array(values)


def _relative_difference(a, b) -> float:
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


@pytest.mark.mpi
@pytest.mark.parametrize("domain", [Domain(1, "interval", 20.0, None, 20, 1), Domain(1, "interval", 20.0, None, 20, 2),
                                    Domain(2, "rectangle", 20.0, None, 8, 1), Domain(2, "rectangle", 20.0, None, 8, 2),
                                    Domain(2, "half-disk", 20.0, None, 8, 2)],
                         ids=["interval-P1", "interval-P2", "rectangle-P1", "rectangle-P2", "curved-half-disk-P2"])
def test_rule_is_exact_for_the_homogeneous_jacobian_and_mass(domain):
    model, default = _matrices(domain)
    curved = _compat.geometry_degree(model.mesh) > 1
    degree = default_quadrature_degree(domain.degree, _compat.geometry_degree(model.mesh))
    default = [_values(model, A) for A in default]
    higher_model, higher = _matrices(domain, degree + 4)
    higher = [_values(higher_model, A) for A in higher]
    # the check can fail: a lower rule is not exact (on curved cells the straight cells' 2p)
    lower_model, lower = _matrices(domain, degree - (2 if curved else 1))
    lower = [_values(lower_model, A) for A in lower]
    # on curved cells the stiffness integrand holds the inverse of the coordinate map's Jacobian, a
    # rational function no rule integrates exactly: there the mass alone is exact
    for A, B, C in list(zip(default, higher, lower))[1 if curved else 0:]:
        assert _relative_difference(A, B) < 1e-13
        assert _relative_difference(C, B) > 1e-6


def test_a_rule_outside_its_range_is_refused():
    with pytest.raises(InputError, match="quadrature_degree 0 is outside the allowed range"):
        spatial_model(PARAMS, Domain(1, "interval", 10.0, None, 10, 1), 0.6, quadrature_degree=0)


def test_pressure_of_a_phase_separated_state_keeps_the_elements_rate():
    """The stable one-cluster state at f = 0.8 on [0, 100] (fig3, Gamma = 0.9), P1 and P2 at 4, 8
    and 16 cells per diameter. At L = 100 the finite-size part of P - P* is below every mesh's
    error here (it falls like the square of the gas plateau's, 8e-10), so P - P* is the
    discretisation error, and it must fall at h^2p with the default rule. The rule's own share
    of it, against a rule two degrees higher, must be small on every mesh; a rule one degree
    lower than the default fails that (it keeps the rate but multiplies the error by ~10)."""
    length, f = 100.0, 0.8
    star = float(binodal(PARAMS, GAMMA).P[0])
    coarse, _, state = ps.cluster_state(PARAMS, length, f, GAMMA)

    def pressures(degree, quadrature_degree):
        out = []
        for per_diameter in (4, 8, 16):
            fine = spatial_model(PARAMS, Domain(1, "interval", length, None, int(per_diameter * length), degree), f, GAMMA,
                                 quadrature_degree=quadrature_degree)
            ps.solve_at(fine, ps.transfer(coarse, state, fine), f)
            out.append(ps.coexistence(fine)["p"])
        return np.array(out)

    for degree, slack in ((1, 0.05), (2, 0.05)):
        rule = default_quadrature_degree(degree)
        default, higher, lower = (pressures(degree, q) for q in (rule, rule + 2, rule - 1))
        error = default - star
        rates = np.log2(np.abs(error[:-1] / error[1:]))
        assert np.all(np.abs(rates - 2 * degree) < slack), rates
        assert np.all(np.abs(default - higher) < 0.02 * np.abs(error))
        assert np.all(np.abs(lower - higher) > np.abs(error))
