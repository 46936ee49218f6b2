"""Multi-cluster states of the half-disk and stripes of the rectangle by unfolding
(forms.half_disk_states): steady states of the full domain, their clusters, and their stability
against what the physics requires (two clusters that exchange mass, or n stripe fronts under a
mass constraint, are saddles), and the unfolding against a direct computation on the half-disk."""
import math

import numpy as np
import pytest
from petsc4py import PETSc

from bifurcation.errors import InputError
from bifurcation.newton import LinearSystem
from forms import half_disk_states as hd
from forms import phase_separated as ps
from forms.parameters import preset
from forms.spatial import Domain

GAMMA, F = 0.9, 0.85
# The cheapest disk whose wall clusters stay apart at f = 0.85: diameter 40 (about 13 gas decay
# lengths), cell size 0.5 (P1) as the half-disk tests of forms.phase_separated use
DIAMETER, CELLS = 40.0, 80


def test_unfolding_refuses_domains_that_are_not_mirror_copies():
    quarter = Domain(2, "quarter-disk", 40.0, None, 80, 1)
    with pytest.raises(InputError, match="diameter"):
        hd.images(np.zeros((1, 2)), quarter, Domain(2, "half-disk", 30.0, None, 60, 1))
    with pytest.raises(InputError, match="no unfolding from a quarter-disk onto a disk"):
        hd.images(np.zeros((1, 2)), quarter, Domain(2, "disk", 40.0, None, 80, 1))
    with pytest.raises(InputError, match="mirror copies"):
        hd.images(np.zeros((1, 2)), Domain(2, "rectangle", 30.0, 6.0, 60, 1), Domain(2, "rectangle", 45.0, 6.0, 90, 1))
    with pytest.raises(InputError, match="copies"):
        hd.stripes(preset("fig3"), 30.0, 6.0, 60, F, GAMMA, (1,))
    # the images of the half-disk's points are the quarter-disk's (|x|, y); of the rectangle's, mirrored at x = L
    points = np.array([[-3.0, 2.0], [4.0, 1.0]])
    assert np.array_equal(hd.images(points, quarter, Domain(2, "half-disk", 40.0, None, 80, 1)), [[3.0, 2.0], [4.0, 1.0]])
    mirrored = hd.images(np.array([[40.0, 1.0], [70.0, 2.0]]), Domain(2, "rectangle", 30.0, 6.0, 60, 1),
                         Domain(2, "rectangle", 90.0, 6.0, 180, 1))
    assert np.allclose(mirrored, [[20.0, 1.0], [10.0, 2.0]])


@pytest.fixture(scope="module")
def states():
    result = hd.half_disk_states(preset("fig3"), DIAMETER, CELLS, F, GAMMA)
    yield {state.kind: state for state in result}
    for state in result:
        state.destroy()


def _scaled_residual(model, state) -> float:
    system = LinearSystem(model.problem, "f")
    try:
        system.load(state)
        system.residual()
        system.jacobian()
        return system.scaled_residual()
    finally:
        system.destroy()


def test_unfolded_states_are_steady_states_of_the_half_disk(states):
    assert set(states) == set(hd.KINDS)
    for kind, state in states.items():
        assert state.model.domain.shape == "half-disk" and state.f == F
        # Newton converged from the interpolated guess (else unfolded raises); the residual at the
        # result, assembled afresh, is at round-off, while the guess was genuinely interpolated
        # (the meshes do not match) and yet close: the quarter-disk's state is the half-disk's
        assert _scaled_residual(state.model, state.state) < 1e-10, kind
        assert 1e-6 < state.change < 0.1, (kind, state.change)


def _angles(points) -> np.ndarray:
    return np.degrees(np.arctan2(points[:, 1], points[:, 0]))


def test_each_state_has_its_clusters(states):
    a = DIAMETER / 2
    pair = hd.clusters(states["wall pair"].model, states["wall pair"].state.u)
    assert states["wall pair"].clusters == len(pair) == 2
    # one at each end of the diameter, mirror images of each other: equal sizes, opposite centroids
    left, right = sorted(pair, key=lambda points: points[:, 0].mean())
    assert np.all(left[:, 0] < 0) and np.all(right[:, 0] > 0)
    assert abs(len(left) / len(right) - 1) < 0.05
    assert abs(left[:, 0].mean() + right[:, 0].mean()) < 0.02 * a
    (centre,) = hd.clusters(states["centre"].model, states["centre"].state.u)
    assert states["centre"].clusters == 1
    r = np.hypot(centre[:, 0], centre[:, 1])
    assert r.min() < 0.05 * a and r.max() < 0.95 * a  # round the centre, clear of the arc
    (ring,) = hd.clusters(states["ring"].model, states["ring"].state.u)
    assert states["ring"].clusters == 1
    r = np.hypot(ring[:, 0], ring[:, 1])
    # one annulus: along the whole arc, from one end of the diameter to the other, round a gas centre
    assert r.min() > 0.3 * a and r.max() > 0.99 * a
    covered = np.histogram(_angles(ring[r > 0.95 * a]) % 360, bins=36, range=(0, 180))[0]
    assert np.all(covered > 0)


def test_states_with_an_odd_unstable_mode_are_never_reported_stable(states):
    pair = states["wall pair"]
    record = pair.stability
    # the larger cluster grows at the smaller one's expense through the gas: at least one unstable
    # eigenvalue, or one too small to resolve (marginal), never a stable count
    assert record["n_unstable"] >= 1 or record["marginal"]
    # that exchange is odd in x (one cluster gains what the other loses): the quarter-disk, which
    # holds only states even in x, lacks it, so the half-disk has more unstable modes than the quarter
    assert pair.reduced is not None and record["n_unstable"] > pair.reduced["n_unstable"]
    # a centred cluster (or the ring's gas bubble) can slide along the diameter towards the arc, as
    # the centred cluster of a 1D box slides towards a wall (its Morse index 1): a mode odd in x again
    for kind in ("centre", "ring"):
        state = states[kind]
        assert state.stability["n_unstable"] + state.stability["marginal"] > state.reduced["n_unstable"], kind
    for state in states.values():
        assert math.isfinite(state.stability["floor"]) and 0 < state.stability["floor"] < 1e-6


def test_the_half_disks_spectrum_holds_the_quarter_disks(states):
    # The quarter-disk's eigenmodes, mirrored, are the half-disk's modes even in x: each eigenvalue
    # computed on the quarter-disk is one of the half-disk's, to the difference of the two meshes'
    # errors (measured at most 2e-4 relative), while the half-disk has the odd ones besides
    for kind, state in states.items():
        half = np.array(state.stability["eigenvalues_re"])
        for value in state.reduced["eigenvalues_re"][:3]:
            assert np.min(np.abs(half - value)) < 1e-2 * abs(value), (kind, value, half)


def test_the_wall_pair_continued_on_the_half_disk_stays_a_saddle(states):
    pair = states["wall pair"]
    rows = hd.follow_on(pair, max_steps=4)
    # the continuation starts at the unfolded state, and the exchange of mass stays unstable along it
    assert rows[0]["f"] == pytest.approx(F, abs=1e-12) and rows[0]["n_unstable"] == pair.stability["n_unstable"]
    assert len(rows) > 1 and max(row["f"] for row in rows) > F
    assert all(row["n_unstable"] >= 1 or row["marginal"] for row in rows)


def _fronts(state) -> int:
    """Changes of side of the midpoint between gas and dense phase along the rectangle's mid-line."""
    x, u = hd.gathered_field(state.model, state.state.u)
    rows = np.unique(np.round(x[:, 1], 9))
    middle = rows[np.argmin(np.abs(rows - state.model.domain.rect_width / 2))]
    line = np.abs(x[:, 1] - middle) < 1e-9
    order = np.argsort(x[line, 0])
    n = 1 / (1 + np.exp(u[line][order]))
    dense = n > 0.5 * (n.max() + n.min())
    return int(np.count_nonzero(dense[1:] != dense[:-1]))


@pytest.fixture(scope="module")
def stripes():
    result = hd.stripes(preset("fig3"), 30.0, 6.0, 60, F, GAMMA, (2, 3))
    yield result
    for state in result:
        state.destroy()


def test_n_stripe_fronts_have_n_minus_one_unstable_eigenvalues(stripes):
    # The mass-constrained n-layer state's Morse index is n - 1 (as for Cahn-Hilliard): the
    # y-invariant perturbations are the interval's, and those varying along y (k_y >= pi/6 here)
    # are damped by the fronts' stiffness F k_y^2 besides, far beyond the exp(-d/xi) of the
    # fronts' interaction. The crossed-diagonal mesh mirrors onto itself: the dofs are copied.
    for n, state in zip((2, 3), stripes):
        assert state.model.domain.length == n * 30.0
        assert _fronts(state) == n
        assert state.change < 1e-6
        record = state.stability
        assert not record["marginal"] and record["n_unstable"] == n - 1
        values = np.array(record["eigenvalues_re"])
        assert values[n - 2] > 1e3 * record["floor"] and values[n - 1] < 0
    # the one-front stripe it came from is stable (after its fold)
    assert stripes[0].reduced["n_unstable"] == 0 and not stripes[0].reduced["marginal"]


def test_the_unfolded_centred_cluster_is_the_half_disks_own(states):
    # The half-disk's centred cluster found directly: switching at its m = 0 branch point (no
    # quarter-disk, no interpolation), on the same mesh. Both are the half-disk's discrete steady
    # state, so they agree to Newton's tolerance, far below the interpolation's error (state.change).
    params = preset("fig3")
    unfolded = states["centre"]
    model, direct = hd.switched_state(params, Domain(2, "half-disk", DIAMETER, None, CELLS, 1), "m = 0, l = 1", F,
                                      GAMMA, "centre")
    try:
        assert ps.coexistence(model)["p"] == pytest.approx(unfolded.p, rel=1e-9)
        difference = direct.u.copy()
        difference.axpy(-1.0, unfolded.state.u)
        assert difference.norm(PETSc.NormType.NORM_INFINITY) < 1e-3 * unfolded.change
        difference.destroy()
    finally:
        direct.destroy()


def test_the_interpolation_error_converges_under_refinement():
    # Newton's correction of the unfolded guess is the error of carrying the quarter-disk's discrete
    # state onto the half-disk's mesh: linear interpolation and both meshes' own errors, all O(h^2)
    # for P1. Measured on the centred cluster (entered without a continuation) at cell sizes 1, 0.5
    # and 0.25: the order must approach 2 (measured 1.68 and 1.74: corrections 0.054, 0.017, 0.0050;
    # the gmsh meshes are not nested, so the order is only near its asymptote).
    params = preset("fig3")
    changes = []
    for cells in (40, 80, 160):
        (state,) = hd.half_disk_states(params, DIAMETER, cells, F, GAMMA, ("centre",))
        changes.append(state.change)
        state.destroy()
    rates = np.log2(np.array(changes[:-1]) / np.array(changes[1:]))
    assert np.all(rates > 1.5), (changes, rates)


@pytest.mark.mpi
def test_unfolding_is_the_same_on_every_rank_count():
    # the quarter-disk's field is gathered on every rank and each interpolates at its own dofs: Newton
    # converges on the half-disk whatever the partition, to one cluster, counted on every rank alike
    (state,) = hd.half_disk_states(preset("fig3"), DIAMETER, 40, F, GAMMA, ("centre",))
    comm = state.model.mesh.comm
    assert _scaled_residual(state.model, state.state) < 1e-10
    assert comm.allgather(state.clusters) == [1] * comm.size
    assert state.stability["n_unstable"] + state.stability["marginal"] >= 1
    state.destroy()
