"""The spatial problem under MPI: the same spectra and branch points on 1, 2 and 3 ranks."""
import json
import math
import sys

import numpy as np
import pytest

from conftest import ROOT, launch, run_env

MPIRUN = ["mpirun", "--allow-run-as-root", "--oversubscribe"]


def _all_branches(ranks: list[int], *args: str) -> list[dict]:
    """The JSON of `branches` run with the same arguments on each number of ranks, one run after
    another (side by side, 1 + 2 + 3 ranks oversubscribed two cores threefold)."""
    outputs = []
    for n in ranks:
        command = [*MPIRUN, "-n", str(n), sys.executable, "-m", "bifurcation", "branches", "--json", "--quiet", *args]
        run = launch(command, cwd=ROOT, env=run_env(), capture_output=True, text=True, timeout=600)
        assert run.returncode == 0, run.stderr[-2000:]
        outputs.append(json.loads(run.stdout))
    return outputs


@pytest.mark.mpirun
@pytest.mark.parametrize("args", [("--dim", "1", "--length", "50", "--cells", "200", "--f-start", "0.8", "--f-stop", "0.84",
                                   "--switch-stop", "0.88"),
                                  ("--dim", "2", "--length", "16", "--cells", "16", "--f-start", "0.82", "--f-stop", "0.86",
                                   "--no-switch")])
def test_branch_points_are_the_same_on_1_2_3_ranks(args):
    runs = _all_branches([1, 2, 3], *args)
    if "--no-switch" not in args:  # the switched branches too: the same points
        switched = [run["branches"] for run in runs]
        assert all(len(branches) == 2 and all(b.get("error") is None and "f" in b for b in branches) for branches in switched)
        for half in range(2):
            lengths = {len(branches[half]["p"]) for branches in switched}
            assert len(lengths) == 1 and lengths.pop() > 3
            pressures = np.array([branches[half]["p"] for branches in switched])
            fillings = np.array([branches[half]["f"] for branches in switched])
            assert np.ptp(pressures, axis=0).max() < 1e-8 * pressures.max()
            assert np.ptp(fillings, axis=0).max() < 1e-9
    assert [run["domain"]["ranks"] for run in runs] == [1, 2, 3]
    found = [[(b["kind"], b["multiplicity"]) for b in run["bifurcations"]] for run in runs]
    assert found[0] and found.count(found[0]) == 3
    where = np.array([[b["f"] for b in run["bifurcations"]] for run in runs])
    assert np.ptp(where, axis=0).max() < 1e-10
    counts = [run["homogeneous"]["n_unstable"] for run in runs]
    assert counts.count(counts[0]) == 3
    first = np.array([run["homogeneous"]["eigenvalues"][0][:3] for run in runs])
    assert np.ptp(first, axis=0).max() < 1e-10 * np.abs(first).max()


@pytest.mark.mpi
@pytest.mark.parametrize("dim", [1, 2])
def test_distributed_spectrum_and_branch_point_match_each_rank_alone(comm, dim, several_ranks):
    from mpi4py import MPI

    from bifurcation.continuation import ContinuationSettings, continuation
    from bifurcation.eigen import StabilitySolver
    from forms.parameters import preset
    from forms.spatial import Domain, finite_size_spinodal, spatial_model

    params = preset("fig3")
    domain = Domain(1, "interval", 40.0, None, 120, 1) if dim == 1 else Domain(2, "rectangle", 12.0, None, 12, 1)
    target = finite_size_spinodal(params, math.pi / domain.length)

    def run(communicator):
        model = spatial_model(params, domain, target - 0.004, comm=communicator)
        solver = StabilitySolver(model.problem)
        branch = continuation(model.problem, "f", (target - 0.004, target + 0.004),
                              ContinuationSettings(step=0.002, max_step=0.002), stability=solver)
        solver.destroy()
        return branch

    shared, alone = run(comm), run(MPI.COMM_SELF)
    same = (len(shared.branch_points) == len(alone.branch_points) == 1
            and abs(shared.branch_points[0].value - alone.branch_points[0].value) < 1e-10
            and np.allclose(shared.points[0].stability["eigenvalues_re"], alone.points[0].stability["eigenvalues_re"],
                            rtol=1e-9)
            and [p.stability["n_unstable"] for p in shared.points] == [p.stability["n_unstable"] for p in alone.points])
    assert comm.allreduce(bool(same), op=MPI.LAND)



HALF_DISK = ("--dim", "2", "--domain", "half-disk", "--length", "16", "--f-start", "0.8", "--switch-stop", "0.93")


# the wall cluster (m = 1, a pitchfork whose halves are mirror images) and the axisymmetric m = 0
# branch point (a centre cluster and a ring at the wall). Before the kernel directions' sign was
# fixed, the first case followed the halves under opposite signs on 1 and 2 ranks.
@pytest.mark.mpirun
@pytest.mark.parametrize("args, switched", [(("--f-stop", "0.85"), [(0, 1), (0, -1)]),
                                            (("--f-stop", "0.915", "--switch-at", "2"), [(2, 1), (2, -1)])])
def test_half_disk_switched_branches_are_the_same_on_1_and_2_ranks(args, switched):
    serial, parallel = _all_branches([1, 2], *HALF_DISK, *args)
    assert parallel["domain"]["ranks"] == 2
    label = lambda b: (b["from_branch_point"], b["sign"], b["leaves"], len(b["folds"]))
    assert [label(b) for b in serial["branches"]] == [label(b) for b in parallel["branches"]]
    assert [label(b)[:2] for b in serial["branches"]] == switched
    for one, two in zip(serial["branches"], parallel["branches"]):
        assert one["error"] is None and two["error"] is None and len(one["f"]) == len(two["f"]) > 5
        assert np.abs(np.subtract(one["f"], two["f"])).max() < 1e-10  # measured 6e-14
        assert np.abs(np.divide(one["p"], two["p"]) - 1).max() < 1e-10  # measured 8e-14
        assert one["n_unstable"] == two["n_unstable"]
        for a, b in zip(one["folds"], two["folds"]):
            assert abs(a["f"] - b["f"]) < 1e-10 and abs(a["p"] / b["p"] - 1) < 1e-10
    # the comparison tells the halves apart: even the mirror images differ, by the gmsh mesh's
    # asymmetry, far above that tolerance (so a half followed under the other sign fails it)
    plus, minus = serial["branches"]
    assert np.abs(np.divide(plus["p"][:5], minus["p"][:5]) - 1).max() > 1e-8
