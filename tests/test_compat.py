"""bifurcation._compat on the dolfinx this machine has: each bridge checked on what it must do.

The same tests run on Debian 12 (dolfinx 0.5.2), Debian 13 (dolfinx 0.9.0, `make test-trixie`) and
Debian unstable (dolfinx 0.11, `make test-sid`).
"""
import numpy as np
import pytest
import ufl
from dolfinx import fem
from mpi4py import MPI
from petsc4py import PETSc

from bifurcation import _compat


def _p1_with_boundary_value(value: float):
    domain = _compat.interval_mesh(MPI.COMM_SELF, 4, 2.0)
    V = _compat.function_space(domain, ("Lagrange", 1))
    domain.topology.create_connectivity(0, 1)
    dofs = fem.locate_dofs_geometrical(V, lambda x: np.isclose(x[0], 0.0) | np.isclose(x[0], 2.0))
    return V, dofs, fem.dirichletbc(PETSc.ScalarType(value), dofs, V)


def _dense(A):
    n = A.getSize()[0]
    return A.getValues(range(n), range(n))


def _mass_matrix(V):
    """The compiled P1 mass form and its matrix, assembled without boundary conditions."""
    a = _compat.compile_form(ufl.TrialFunction(V) * ufl.TestFunction(V) * ufl.dx)
    A = _compat.assemble.assemble_matrix(a)
    A.assemble()
    return a, A


def test_set_bc_and_apply_lifting_take_alpha():
    V, dofs, bc = _p1_with_boundary_value(2.0)
    v = ufl.TestFunction(V)
    a, A = _mass_matrix(V)
    x0 = fem.Function(V)
    x0.x.array[:] = 0.5
    b = _compat.assemble.create_vector(_compat.compile_form(v * ufl.dx))
    b.set(0.0)
    _compat.apply_lifting(b, [a], [[bc]], x0=[_compat.petsc_vector(x0)], alpha=3.0)
    lifted = np.zeros(b.getSize())
    lifted[dofs] = 2.0 - 0.5
    expected = -3.0 * _dense(A) @ lifted
    assert np.allclose(b.getArray(), expected, rtol=1e-14, atol=1e-14)
    _compat.set_bc(b, [bc], _compat.petsc_vector(x0), alpha=3.0)
    assert np.allclose(b.getArray()[dofs], 3.0 * (2.0 - 0.5), rtol=1e-15)
    _compat.set_bc(b, [bc], alpha=0.0)  # the default x0: no offset
    assert np.all(b.getArray()[dofs] == 0.0)


def test_assemble_matrix_puts_diagonal_on_the_dirichlet_rows():
    # `diagonal` in dolfinx up to 0.10, `diag` in 0.11; also into an existing Mat.
    V, dofs, bc = _p1_with_boundary_value(2.0)
    a, free = _mass_matrix(V)
    A = _compat.assemble.create_matrix(a)
    _compat.assemble.assemble_matrix(A, a, bcs=[bc], diagonal=5.0)
    A.assemble()
    expected = _dense(free)
    expected[dofs, :] = expected[:, dofs] = 0.0
    expected[dofs, dofs] = 5.0
    assert np.allclose(_dense(A), expected, rtol=1e-14, atol=1e-15)


def test_create_vector_is_laid_out_as_the_test_space():
    # 0.11 builds the Vec from the space, older releases from the form: the same layout either way.
    domain = _compat.interval_mesh(MPI.COMM_SELF, 5, 2.0)
    V = _compat.function_space(domain, ("Lagrange", 2))
    L = _compat.compile_form(ufl.TestFunction(V) * ufl.dx)
    b = _compat.assemble.create_vector(L)
    assert b.getSize() == 2 * 5 + 1
    b.set(0.0)
    _compat.assemble.assemble_vector(b, L)
    assert b.sum() == pytest.approx(2.0, rel=1e-14)  # the basis sums to 1: the integral of 1 over [0, 2]


def test_assemble_offers_only_what_is_spelled_the_same_in_both():
    # set_bc and apply_lifting through `assemble` would work on one release only.
    assert not hasattr(_compat.assemble, "set_bc") and not hasattr(_compat.assemble, "apply_lifting")


def test_compile_form_hands_on_both_option_sets(tmp_path):
    # Options reach FFCx (they are part of the module's hash) and the JIT (where it caches).
    domain = _compat.interval_mesh(MPI.COMM_SELF, 2, 1.0)
    V = _compat.function_space(domain, ("Lagrange", 1))
    form = ufl.TestFunction(V) * ufl.dx
    jit = {"cache_dir": str(tmp_path)}
    modules = lambda: {p.name for p in tmp_path.iterdir() if p.name.startswith("libffcx_forms_") and p.suffix == ".c"}
    _compat.compile_form(form, jit_options=jit)
    assert len(modules()) == 1
    _compat.compile_form(form, form_compiler_options={"table_rtol": 1e-3}, jit_options=jit)
    assert len(modules()) == 2


def test_forms_hash_the_same_before_and_after_a_compilation(tmp_path):
    # FFCx 0.5 used to change the mesh's coordinate element on its first compilation, and with
    # it every later signature (issue 7); on meshes from _compat there is nothing left to change.
    domain = _compat.interval_mesh(MPI.COMM_SELF, 3, 1.0)
    V = _compat.function_space(domain, ("Lagrange", 1))
    u = fem.Function(V)
    build = lambda: ufl.exp(u) * ufl.TestFunction(V) * ufl.dx
    before = build().signature()
    _compat.compile_form(u * u * ufl.dx, jit_options={"cache_dir": str(tmp_path)})
    assert build().signature() == before


def test_meshes_and_geometry_degree():
    line = _compat.interval_mesh(MPI.COMM_SELF, 5, 3.0)
    assert _compat.geometry_degree(line) == 1
    assert np.isclose(line.geometry.x[:, 0].max(), 3.0) and line.topology.index_map(1).size_local == 5
    square = _compat.rectangle_mesh(MPI.COMM_SELF, (2.0, 1.0), (4, 2))
    assert square.topology.index_map(2).size_local == 4 * 2 * 4  # crossed: four triangles a rectangle
    assert np.allclose(square.geometry.x[:, :2].max(axis=0), [2.0, 1.0])
    right = _compat.rectangle_mesh(MPI.COMM_SELF, (1.0, 1.0), (3, 3), diagonal="right")
    assert right.topology.index_map(2).size_local == 3 * 3 * 2


def test_expression_interpolates_exactly_in_its_space():
    domain = _compat.interval_mesh(MPI.COMM_SELF, 3, 1.0)
    V = _compat.function_space(domain, ("Lagrange", 2))
    assert _compat.interpolation_points(V).shape == (3, 1)  # P2 on an interval: 3 reference points
    x = ufl.SpatialCoordinate(domain)
    u = fem.Function(V)
    u.interpolate(_compat.expression(x[0] ** 2 - x[0], V))
    error = fem.assemble_scalar(_compat.compile_form((u - (x[0] ** 2 - x[0])) ** 2 * ufl.dx))
    assert abs(error) < 1e-28


@pytest.mark.parametrize("family, degree, interpolated", [("Lagrange", 2, True), ("DG", 1, True),
                                                           ("Lagrange", 1, False), ("DG", 0, False)])
def test_output_function_gives_what_xdmf_writes(tmp_path, family, degree, interpolated):
    domain = _compat.interval_mesh(MPI.COMM_SELF, 4, 1.0)
    V = _compat.function_space(domain, (family, degree))
    u = fem.Function(V, name="rho")
    x = ufl.SpatialCoordinate(domain)
    u.interpolate(_compat.expression(1 + x[0], V))
    out = _compat.output_function(u)
    assert (out is not u) == interpolated and out.name == "rho"
    if interpolated:  # 1 + x is in P1: the interpolant at the nodes is exact
        nodes = out.function_space.tabulate_dof_coordinates()[:, 0]
        assert np.allclose(out.x.array, 1 + nodes, rtol=1e-14)
    with _compat.xdmf_file(MPI.COMM_SELF, tmp_path / "rho.xdmf", "w") as xdmf:
        xdmf.write_mesh(domain)
        xdmf.write_function(out, 0.0)
    assert (tmp_path / "rho.h5").stat().st_size > 0


@pytest.mark.mpi
def test_owned_sizes_add_up_to_the_global_size(comm):
    domain = _compat.interval_mesh(comm, 7 * comm.size, 1.0)
    V = _compat.function_space(domain, ("Lagrange", 1))
    assert comm.allreduce(_compat.owned_size(V)) == 7 * comm.size + 1
    u = fem.Function(V)
    u.x.array[:] = comm.rank
    _compat.scatter_forward(u)
    assert _compat.petsc_vector(u).getSize() == 7 * comm.size + 1


def test_gmsh_disk_to_mesh():
    pytest.importorskip("gmsh", reason="python3-gmsh is not installed")
    with _compat.gmsh_session() as gmsh:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("disk")
        disk = gmsh.model.occ.addDisk(0, 0, 0, 1.0, 1.0)
        gmsh.model.occ.synchronize()
        gmsh.model.addPhysicalGroup(2, [disk], 1)
        gmsh.option.setNumber("Mesh.CharacteristicLengthMax", 0.3)
        gmsh.model.mesh.generate(2)
        domain, cell_tags, facet_tags = _compat.gmsh_model_to_mesh(gmsh.model, MPI.COMM_SELF, 0, 2)
    area = fem.assemble_scalar(_compat.compile_form(fem.Constant(domain, PETSc.ScalarType(1.0)) * ufl.dx(domain=domain)))
    assert area == pytest.approx(np.pi, rel=0.05)
    assert set(np.unique(cell_tags.values)) == {1}


def test_a_disk_is_meshed_off_the_main_thread():
    # gmsh sets SIGINT's handler, which Python allows only on the main thread: pytest-xdist 3.1
    # (execnet 1.9) sometimes runs a worker's tests in another thread
    import threading

    from forms.spatial import Domain

    pytest.importorskip("gmsh", reason="python3-gmsh is not installed")
    built, failures = [], []

    def build():
        try:
            built.append(Domain(dim=2, shape="half-disk", length=6.0, cells=6).build(MPI.COMM_SELF))
        except Exception as error:  # noqa: BLE001 - reported by the assertion below
            failures.append(error)

    thread = threading.Thread(target=build)
    thread.start()
    thread.join()
    assert not failures and built[0].topology.index_map(2).size_local > 0
