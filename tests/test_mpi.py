"""Collective tests: run serially and under `mpirun -n 2` (make test-mpi)."""
import json

import numpy as np
import pytest

from bifurcation import io
from forms import closures as cl
from forms.homogeneous import homogeneous_state
from forms.parameters import preset

pytestmark = pytest.mark.mpi


def _agree(comm, ok: bool) -> bool:
    from mpi4py import MPI

    return comm.allreduce(bool(ok), op=MPI.LAND)


def test_root_writes_once_and_every_rank_reads_it(comm, tmp_path_factory):
    folder = comm.bcast(str(tmp_path_factory.mktemp("io")) if comm.rank == 0 else None)
    data = {"f": np.array([0.1, 0.2]), "p": np.float64(1.5), "ranks": comm.size}
    if io.is_root():
        io.write_json(f"{folder}/result.json", data)
    comm.barrier()
    read = json.loads(open(f"{folder}/result.json").read())
    assert _agree(comm, read == {"f": [0.1, 0.2], "p": 1.5, "ranks": comm.size})
    with pytest.raises(ValueError):
        io.dumps({"p": float("nan")})


def test_homogeneous_states_do_not_depend_on_how_the_points_are_split(comm):
    # The points of a (f, Gamma) grid, shuffled and cut into three shares per rank (so that one
    # rank splits the grid too), dealt to the ranks in turn; gathered and put back by index, they
    # must equal every point solved alone, bit for bit (points converge independently of each
    # other), and so must the whole grid solved at once.
    params = preset("fig3")
    f, gamma = (a.ravel() for a in np.meshgrid(np.linspace(0.01, 0.999, 23), np.linspace(0.61, 4.0, 7)))
    order = np.random.default_rng(7).permutation(f.size)
    shares = np.array_split(order, 3 * comm.size)  # 54, 54 and 53 points on one rank
    mine = [(share, homogeneous_state(params, f[share], gamma[share]).p) for share in shares[comm.rank::comm.size]]
    assembled = np.full(f.size, np.nan)
    for part in comm.allgather(mine):
        for share, p in part:
            assembled[share] = p
    alone = np.array([homogeneous_state(params, f[i], gamma[i]).p for i in range(f.size)]).ravel()
    whole = homogeneous_state(params, f, gamma).p
    assert _agree(comm, np.array_equal(assembled, alone) and np.array_equal(whole, alone))


def test_ufl_closures_match_numpy(comm):
    # The same closure code, handed UFL constants instead of floats, assembled by dolfinx
    # over a distributed unit interval: integral of a constant = the constant.
    import ufl
    from dolfinx import fem, mesh
    from petsc4py import PETSc

    domain = mesh.create_unit_interval(comm, 4 * comm.size)
    eps = fem.Constant(domain, PETSc.ScalarType(0.5))
    P = fem.Constant(domain, PETSc.ScalarType(1.0))
    gamma = fem.Constant(domain, PETSc.ScalarType(0.9))
    params = preset("fig3", gradient_flux=True)
    k = cl.Coefficients.from_parameters(params, gamma)
    dx = ufl.dx(domain=domain)
    forms = {name: fem.form(getattr(cl, name)(eps, P, k) * dx) for name in ("source", "flux_coefficient", "conductivity")}
    worst = 0.0
    for eps_value, P_value, gamma_value in [(0.5, 1.0, 0.9), (1e-30, 2.5, 1.2), (1e-300, 1e-7, 0.6 + 1e-6), (40.0, 0.1, 3.0)]:
        eps.value, P.value, gamma.value = eps_value, P_value, gamma_value
        reference = cl.Coefficients.from_parameters(params, gamma_value)
        for name, form in forms.items():
            assembled = comm.allreduce(fem.assemble_scalar(form))
            expected = getattr(cl, name)(eps_value, P_value, reference)
            worst = max(worst, abs(assembled - expected) / abs(expected))
    assert _agree(comm, worst < 1e-13)
