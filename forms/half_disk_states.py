"""Multi-cluster states of the half-disk (and stripes of the rectangle) by unfolding.

Geometry. The half-disk y >= 0 of `forms.spatial.Domain` has no-flux walls on its arc and its
diameter; the quarter-disk x, y >= 0 has them on its arc and on both radii. A steady state of the
quarter-disk, mirrored x -> -x, is a steady state of the half-disk: the no-flux condition on the
radius x = 0 is the mirror symmetry, and the mass constraint (a mean) and the uniform pressure are
unchanged. The quarter-disk holds only the half-disk's states that are symmetric about x = 0, and
in exchange it has no mode that breaks that symmetry: it is where such states are well
conditioned. The three states of the half-disk (`quarter_disk_states`, `half_disk_states`):

* the wall pair: switched (`forms.phase_separated.follow`) at the quarter-disk's first branch
  point, the Neumann mode cos(2 theta) J_2, the stretch of the half whose cluster sits at the
  corner where the arc meets the x-axis, clear of the other radius. Unfolded, a cluster at each
  end of the half-disk's diameter with the gas between them.
* the centred cluster: the 1D front bent round (`forms.round_cluster.cluster_guess`'s idea), dense
  inside, Newton at fixed f; unfolded, a cluster at the middle of the diameter.
* the ring: the same front bent the other way, dense along the arc round a gas bubble; unfolded,
  one dense annulus along the arc. (The m = 0 branch point's ring half is a ring only near the
  branch point; see `quarter_disk_states`.)

The gmsh meshes of the quarter- and the half-disk do not match, so the state is carried over by
interpolation (`unfold`): u = ln(zeta - 1), smooth through the fronts, at the half-disk's dof
coordinates (|x|, y), piecewise linear on the Delaunay triangles of the quarter-disk's dofs
(gathered on every rank), and then corrected by Newton at fixed f on the half-disk
(`forms.phase_separated.solve_at`): the result is the half-disk's own discrete steady state,
and how far Newton moves the interpolated guess is the interpolation's error. On the rectangle
[0, L] x [0, W] the crossed-diagonal mesh is mirror symmetric about x = L, so that the mirror's
dofs are the images of the source's and the nodal values are copied exactly, as on the interval
(`forms.reflection.mirrored`); `unfold` recognises such a match and copies.

Physics. Two clusters that can exchange mass through the gas are a saddle: the larger one grows
at the smaller one's expense (coarsening), and the rate of that exchange is set by the gas's
exponential tails between them, of order exp(-d/xi) (d the gas's width between them, xi =
`forms.phase_separated.gas_decay_length`). So the two-cluster state has an unstable eigenvalue
on the half-disk, which the quarter-disk does not see (its perturbation is odd in x), and so
have the centred cluster and the ring's gas bubble, which slide along the diameter towards the
arc, as the centred cluster of a 1D box slides towards a wall. The
eigen-analysis is made on the half-disk (`analyse`: eigenvalues nearest zero, n_unstable,
marginal and the resolution floor, `bifurcation.eigen`), where an eigenvalue below the floor is
reported as marginal, never as stable. On the rectangle, n stripes (n fronts, from the one-front
state mirrored n - 1 times) have Morse index n - 1, that of an n-layer state under a mass
constraint: the y-invariant perturbations are the interval's, and every perturbation that varies
along y is damped by the front's stiffness F k_y^2 besides.

`count_clusters` counts the connected dense regions of a state: the dofs where n = 1/zeta lies
above the midpoint of the gas plateau 1/(1 + eps_max) and the dense plateau 1/(1 + eps_min),
connected through the short edges of the Delaunay triangulation of the dof coordinates (the
domains are convex). `follow_on` continues an unfolded state in f on the full domain.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

from bifurcation.continuation import ContinuationSettings, continuation
from bifurcation.eigen import StabilitySolver
from bifurcation.events import Fold
from bifurcation.errors import ConvergenceError, InputError
from bifurcation.newton import State, load_field
from bifurcation.switching import ConfirmedStability
from forms import phase_separated as ps
from forms.homogeneous import spinodal
from forms.parameters import ModelParameters
from forms.reflection import mirror_coordinates
from forms.round_cluster import FlatFront, flat_front
from forms.spatial import Domain, SpatialModel, finite_size_spinodal, mode_wavenumber, spatial_model

__all__ = ["HalfDiskState", "KINDS", "UNFOLD_NEWTON", "gathered_field", "images", "unfold", "unfolded", "clusters",
           "count_clusters", "stability_record", "analyse", "follow_on", "switched_state", "quarter_disk_states", "half_disk_states", "stripes"]

log = logging.getLogger(__name__)

# The unfolded guess is a steady state up to the interpolation error: Newton must converge from it
# within these iterations, else the unfolding is wrong (ConvergenceError).
UNFOLD_NEWTON = {"max_iterations": 12, "step_tolerance": 1e-12}
MATCH = 1e-9  # relative to the domain's length: a target dof this near a source dof's image is that dof
KINDS = ("wall pair", "centre", "ring")  # the half-disk states that `quarter_disk_states` builds


@dataclass
class HalfDiskState:
    """One state on its full domain: where it came from, its clusters and its stability.

    change: max |u - u_guess| over the dofs, Newton's correction of the unfolded guess (0 for an
    exact copy; the interpolation's error otherwise). stability: `bifurcation.eigen.Stability`'s
    record (eigenvalues by descending real part, n_unstable, marginal, floor, ...) on the full
    domain; reduced: the same on the reduced domain the state was built on (it lacks the modes
    that break the mirror symmetry)."""

    kind: str
    model: SpatialModel = field(repr=False)
    state: State = field(repr=False)
    f: float
    p: float
    clusters: int
    change: float
    stability: dict
    seconds: dict
    reduced: dict | None = None

    def summary(self) -> dict:
        """The numbers of the state (no mesh objects)."""
        return {"kind": self.kind, "f": self.f, "p": self.p, "clusters": self.clusters, "change": self.change,
                "unknowns": self.model.problem.size() + 1, "stability": self.stability, "reduced": self.reduced,
                "seconds": self.seconds}

    def destroy(self) -> None:
        self.state.destroy()


def gathered_field(model: SpatialModel, u: PETSc.Vec) -> tuple[np.ndarray, np.ndarray]:
    """(dof coordinates (n, gdim), values) of a field Vec over every rank's owned dofs, on every rank."""
    V = model.problem.u.function_space
    n = V.dofmap.index_map.size_local
    gdim = model.mesh.geometry.dim
    comm = model.mesh.comm
    coordinates = np.vstack(comm.allgather(V.tabulate_dof_coordinates()[:n, :gdim]))
    values = np.concatenate(comm.allgather(np.array(u.getArray(readonly=True)[:n])))
    return coordinates, values


def images(points: np.ndarray, source: Domain, target: Domain) -> np.ndarray:
    """The points of `source` whose state the `target` points repeat: (|x|, y) from the half-disk to the
    quarter-disk; from a rectangle (or interval) `copies` times as long, the mirror images about its
    copies' common walls x = L, 2 L, ... (`forms.reflection.mirror_coordinates`)."""
    if (source.shape, target.shape) == ("quarter-disk", "half-disk"):
        if target.length != source.length:
            raise InputError(f"the half-disk's diameter {target.length:g} differs from the quarter-disk's {source.length:g}")
        return np.column_stack([np.abs(points[:, 0]), points[:, 1]])
    if source.shape == target.shape and source.shape in ("interval", "rectangle"):
        copies = target.length / source.length
        if abs(copies - round(copies)) > MATCH or round(copies) < 2 or (source.dim == 2 and target.rect_width != source.rect_width):
            raise InputError(f"a {target.shape} of length {target.length:g} is not 2 or more mirror copies of one of "
                             f"length {source.length:g} (and the same width)")
        mapped = points.copy()
        mapped[:, 0] = mirror_coordinates(points[:, 0], source.length, round(copies), False)
        return mapped
    raise InputError(f"no unfolding from a {source.shape} onto a {target.shape}: quarter-disk onto half-disk, "
                     "or interval/rectangle onto its mirror copies")


def unfold(source: SpatialModel, state: State, target: SpatialModel) -> tuple[State, bool]:
    """The state of `source` carried onto `target` by its mirror images (`images`): returns (state, exact),
    the target's field u at each of its dofs from the source's u at the dof's image, copied where every
    image is a source dof (`exact`), else interpolated linearly on the Delaunay triangles of the source's
    dofs (the nearest dof's value beyond their hull, a sliver along a curved wall); scalars and
    parameter copied. The same on every rank: the source's field is gathered on each."""
    from scipy.interpolate import LinearNDInterpolator
    from scipy.spatial import cKDTree

    xs, us = gathered_field(source, state.u)
    V = target.problem.u.function_space
    n = V.dofmap.index_map.size_local
    points = images(V.tabulate_dof_coordinates()[:n, :source.mesh.geometry.dim], source.domain, target.domain)
    distance, nearest = cKDTree(xs).query(points) if n else (np.zeros(0), np.zeros(0, dtype=int))
    comm = target.mesh.comm
    exact = comm.allreduce(float(np.max(distance, initial=0.0)), op=MPI.MAX) <= MATCH * source.domain.length
    if exact:
        values = us[nearest]
    elif xs.shape[1] == 1:
        order = np.argsort(xs[:, 0], kind="stable")
        values = np.interp(points[:, 0], xs[order, 0], us[order])
    else:
        values = LinearNDInterpolator(xs, us)(points) if n else np.zeros(0)
        outside = ~np.isfinite(values)
        values[outside] = us[nearest[outside]]
    u = target.problem.x.duplicate()
    u.getArray()[:n] = values
    u.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
    return State(u, state.s.copy(), state.p), exact


def unfolded(source: SpatialModel, state: State, domain: Domain, f: float) -> tuple[SpatialModel, State, float]:
    """The state of `source` unfolded onto a new model on `domain` (the source's parameters, unknown
    and mass) and corrected there by Newton at fixed f (UNFOLD_NEWTON): returns (model, state, change),
    the state loaded, change = max |u - u_guess| (global), Newton's correction of the unfolded guess."""
    problem = source.problem
    target = spatial_model(source.params, domain, f, problem.get_parameter("gamma"), unknown=source.unknown,
                           mass=source.mass_kind, comm=source.mesh.comm)
    guess, exact = unfold(source, state, target)
    try:
        corrected = ps.solve_at(target, guess, f, UNFOLD_NEWTON)
        difference = corrected.u.copy()
        difference.axpy(-1.0, guess.u)
        change = difference.norm(PETSc.NormType.NORM_INFINITY)
        difference.destroy()
    finally:
        guess.destroy()
    log.info("unfolded onto the %s (%s): Newton moved u by %.3g", domain.shape, "dofs copied" if exact else "interpolated",
             change)
    return target, corrected, change


def _dense(model: SpatialModel, u: PETSc.Vec) -> tuple[np.ndarray, np.ndarray]:
    """(dof coordinates, dense mask) on every rank: n = 1/(1 + e^u) above the midpoint of the gas
    plateau 1/(1 + eps_max) and the dense one 1/(1 + eps_min); nothing dense where they differ by less
    than 0.1 in n (a homogeneous state)."""
    x, values = gathered_field(model, u)
    n = 1.0 / (1.0 + np.exp(values))
    if n.max() - n.min() < 0.1:
        return x, np.zeros(len(n), dtype=bool)
    return x, n > 0.5 * (n.max() + n.min())


def clusters(model: SpatialModel, u: PETSc.Vec) -> list[np.ndarray]:
    """The dense regions of the field u (`_dense`): per region, the coordinates of its dofs (on every
    rank), regions connected through the edges of the Delaunay triangulation of the dof coordinates
    shorter than two cells (runs of consecutive dofs in 1D). Why the length: the straight walls'
    dofs are collinear, and Qhull closes such a hull with slivers whose long edges would join the
    two ends of the half-disk's diameter."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import Delaunay

    x, dense = _dense(model, u)
    if not dense.any():
        return []
    if x.shape[1] == 1:
        order = np.argsort(x[:, 0], kind="stable")
        edges = np.column_stack([order[:-1], order[1:]])
    else:
        simplices = Delaunay(x).simplices
        edges = np.vstack([simplices[:, [i, j]] for i, j in ((0, 1), (1, 2), (2, 0))])
        cell = model.domain.length / model.domain.cells
        edges = edges[np.hypot(*(x[edges[:, 0]] - x[edges[:, 1]]).T) < 2 * cell]
    edges = edges[dense[edges[:, 0]] & dense[edges[:, 1]]]
    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(len(x), len(x)))
    _, labels = connected_components(graph, directed=False)
    return [x[dense & (labels == label)] for label in np.unique(labels[dense])]


def count_clusters(model: SpatialModel, u: PETSc.Vec) -> int:
    """The number of connected dense regions of u (`clusters`)."""
    return len(clusters(model, u))


def stability_record(model: SpatialModel, state: State) -> dict:
    """`bifurcation.eigen.Stability.as_record` of `state` on `model` (loaded there first;
    `forms.phase_separated.STABILITY`, a fresh eigen-solve)."""
    load_field(model.problem, state.u, state.s)
    model.problem.set_parameter("f", state.p)
    solver = StabilitySolver(model.problem, ps.STABILITY)
    try:
        return solver.compute().as_record()
    finally:
        solver.destroy()


def analyse(model: SpatialModel, kind: str, state: State, change: float, seconds: dict,
            reduced: dict | None = None) -> HalfDiskState:
    """`state` on `model` described (`HalfDiskState`): its clusters and its stability there."""
    started = time.perf_counter()
    record = stability_record(model, state)
    log.info("%s on the %s: %d unstable, marginal %s, floor %.3g, largest eigenvalues %s", kind, model.domain.shape,
             record["n_unstable"], record["marginal"], record["floor"],
             ", ".join(f"{v:.4g}" for v in record["eigenvalues_re"][:4]))
    seconds = {**seconds, "stability": time.perf_counter() - started}
    return HalfDiskState(kind, model, state, float(state.p), ps.coexistence(model)["p"], count_clusters(model, state.u),
                         change, record, seconds, reduced)


def follow_on(state: HalfDiskState, bounds: tuple[float, float] = (0.6, 0.97), max_steps: int = 10,
              direction: int = 1) -> list[dict]:
    """A short continuation in f on the full domain from the unfolded state (`direction` +1 towards
    larger f), at most max_steps points within `bounds`, with the stability count at every point
    (`bifurcation.switching.ConfirmedStability`) and folds located: returns
    `forms.phase_separated.rows` (f, p, n_unstable, marginal, floor, ... per point). A continuation
    that stops keeps the points before it (logged)."""
    if not (isinstance(max_steps, int) and max_steps >= 1):
        raise InputError(f"max_steps = {max_steps!r} must be an integer >= 1")
    if direction not in (1, -1):
        raise InputError(f"direction = {direction!r} must be +1 or -1")
    model = state.model
    load_field(model.problem, state.state.u, state.state.s)
    model.problem.set_parameter("f", state.f)
    solver = ConfirmedStability(model.problem, ps.STABILITY)
    settings = replace(ps.CONTINUATION, direction=direction, max_steps=max_steps)
    try:
        branch = continuation(model.problem, "f", bounds, settings, events=[Fold()], stability=solver)
    except ConvergenceError as error:
        branch = getattr(error, "branch", None)
        if branch is None or not branch.points:
            raise
        log.warning("the %s's continuation stopped: %s", state.kind, error)
    finally:
        solver.destroy()
    return ps.rows(branch)


# -- the states ------------------------------------------------------------------------------
def _homogeneous_branch_points(params: ModelParameters, domain: Domain, gamma: float, last: float):
    """The model on `domain` and its homogeneous branch's branch points from 0.005 below the bulk spinodal
    to 0.005 beyond the filling `last` (see `forms.phase_separated.cluster_state` for why from below),
    each labelled by the Neumann mode (`Domain.neumann_modes`) nearest its mode's wavenumber."""
    start = float(spinodal(params, gamma).f[0]) - 0.005
    model = spatial_model(params, domain, start, gamma)
    stability = StabilitySolver(model.problem, ps.STABILITY)
    try:
        branch = continuation(model.problem, "f", (start, last + 0.005), ContinuationSettings(step=0.01, max_step=0.02),
                              stability=stability, keep_event_states=True)
    finally:
        stability.destroy()
    modes = domain.neumann_modes(12)
    labelled = {}
    for point in branch.branch_points:
        k = mode_wavenumber(model, point.modes[0].u)
        label = min(modes, key=lambda mode: abs(mode[0] - k))[2]
        labelled.setdefault(label, point)
    return model, labelled


def _mode_points(params, domain: Domain, gamma: float, labels: tuple[str, ...]):
    """(model, [branch point of each of the Neumann modes `labels` of `domain`])."""
    wanted = {label: k for k, _, label in domain.neumann_modes(12) if label in labels}
    if len(wanted) != len(labels):
        raise InputError(f"{labels} are not all Neumann modes of the {domain.shape}")
    last = max(finite_size_spinodal(params, k, gamma) for k in wanted.values())
    model, points = _homogeneous_branch_points(params, domain, gamma, last)
    missing = [label for label in labels if label not in points]
    for label, point in points.items():
        if label not in labels or missing:
            point.destroy()
    if missing:
        raise ConvergenceError(f"no branch point of the mode(s) {missing} on the {domain.shape}'s homogeneous branch")
    return model, [points[label] for label in labels]


def _where(model: SpatialModel, u: PETSc.Vec) -> str:
    """Where a (quarter-disk) state's dense phase is (`_dense`): "centre" (at every dof within a tenth of
    the radius of the centre), "ring" (at every dof within 5% of the radius of the arc), "corner x" /
    "corner y" (one region at the corner where the arc meets that axis, clear of the other radius, so
    that it stays apart from its mirror image), "homogeneous", or "other"."""
    x, dense = _dense(model, u)
    if not dense.any():
        return "homogeneous"
    r = np.hypot(x[:, 0], x[:, 1])
    a = model.domain.length / 2
    if dense[r < 0.1 * a].all():
        return "centre"
    if dense[r > 0.95 * a].all():
        return "ring"
    clear = 2 * model.domain.length / model.domain.cells  # two cells from the other radius
    for axis, name in ((0, "corner x"), (1, "corner y")):
        corner = np.argmin(np.hypot(x[:, axis] - a, x[:, 1 - axis]))
        if dense[corner] and np.all(x[dense, axis] > clear):
            return name
    return "other"


# How far past the wanted f a switched branch is followed to find its state there. Beyond it, towards
# close packing, the branch costs most (Newton at its round-off floor, failed steps) and decides nothing:
# on the half-disk of diameter 40 (f = 0.85) the centred cluster's branch to 0.97 took 20.7 s, to 0.90
# 6.4 s, and both gave the same state to the bit; so did the quarter-disk's wall pair (8.4 s, 7.4 s).
SEARCH_ABOVE = 0.05


def _state_where(model: SpatialModel, branch: ps.PhaseSeparatedBranch, f: float, want: str) -> State | None:
    """The corrected state at f on `branch` (kept states) where it last crosses f between two points
    whose dense phase is `want` (`_where`); None if it never does. Loaded."""
    table = branch.rows
    crossings = [i for i in range(len(table) - 1) if (table[i]["f"] - f) * (table[i + 1]["f"] - f) <= 0
                 and table[i]["f"] != table[i + 1]["f"]]
    for i in reversed(crossings):
        if all(_where(model, branch.states[j].u) == want for j in (i, i + 1)):
            weight = (f - table[i]["f"]) / (table[i + 1]["f"] - table[i]["f"])
            guess = branch.states[i].copy().scale(1.0 - weight).axpy(weight, branch.states[i + 1])
            try:
                return ps.solve_at(model, guess, f)
            finally:
                guess.destroy()
    return None


def _switched_state(model: SpatialModel, point, f: float, want: str, bounds: tuple[float, float]) -> State:
    """The state at f on the half of the branch switched at `point` whose dense phase is `want` there
    (`_state_where`); both signs tried in turn. Loaded."""
    found = []
    for sign in (1, -1):
        (branch,) = ps.follow(model, point, bounds, stability=False, keep_states=True,
                              switch_settings=replace(ps.SWITCH, signs=(sign,)))
        try:
            state = _state_where(model, branch, f, want)
        finally:
            branch.destroy()
        if state is not None and _where(model, state.u) == want:
            return state
        found.append(f"sign {sign:+d}: " + (branch.switched.error or "no crossing" if state is None
                                              else _where(model, state.u)))
        if state is not None:
            state.destroy()
    raise ConvergenceError(f"no half of the branch at f = {point.value:.6g} on the {model.domain.shape} has its dense "
                           f"phase at the {want} at f = {f}: {'; '.join(found)}")


def switched_state(params: ModelParameters, domain: Domain, mode: str, f: float, gamma: float,
                   where: str) -> tuple[SpatialModel, State]:
    """(model, state): the state at filling f on `domain` (a disk's part) whose dense phase is `where`
    ("centre", "ring", "corner x", "corner y": see `_where`) on the branch switched at the branch point of
    the Neumann mode `mode` (a label of `Domain.neumann_modes`, e.g. "m = 0, l = 1"). Loaded.
    The branch is followed in f from 0.6 to SEARCH_ABOVE past f or past the branch point, whichever
    is higher (at most 0.97): its last crossing of f there is the state."""
    model, (point,) = _mode_points(params, domain, gamma, (mode,))
    try:
        upper = min(0.97, max(f, point.value) + SEARCH_ABOVE)
        return model, _switched_state(model, point, f, where, (0.6, upper))
    finally:
        point.destroy()


def _bent_front_state(model: SpatialModel, front: FlatFront, f: float, ring: bool) -> State:
    """A round cluster (or, with `ring`, a dense ring along the arc round a gas bubble) at filling f: Newton
    at fixed f from the flat front bent round (as `forms.round_cluster.cluster_guess`) at the equimolar
    radius of the lever rule with the flat front's gas plateau. Loaded; ConvergenceError if Newton finds
    another state (`_where`)."""
    a = model.domain.length / 2
    f_gas = 1.0 / (1.0 + math.exp(float(np.max(front.u))))
    dense = (f - f_gas) / (1.0 - f_gas)
    if not 0 < dense < 1:
        raise InputError(f"f = {f} must lie between the gas plateau {f_gas:.6g} and 1 for a {'ring' if ring else 'cluster'}")
    V = model.problem.u.function_space
    n = V.dofmap.index_map.size_local
    r = np.hypot(*V.tabulate_dof_coordinates()[:n, :2].T)
    # the cluster's side of the 1D profile (x < front) inside the radius, or outside it for the ring
    if ring:
        depth = front.front + a * math.sqrt(1.0 - dense) - r
    else:
        depth = front.front - a * math.sqrt(dense) + r
    u = model.problem.x.duplicate()
    u.getArray()[:n] = np.interp(depth, front.x, front.u)
    u.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
    guess = State(u, np.array([math.log(front.p)]), f)
    try:
        state = ps.solve_at(model, guess, f, {"max_iterations": 60, "step_tolerance": 1e-11, "divergence_factor": 1e3})
    finally:
        guess.destroy()
    where, want = _where(model, state.u), "ring" if ring else "centre"
    if where != want:
        state.destroy()
        raise ConvergenceError(f"Newton from a bent front ({want}) at f = {f} found a state dense at the {where}")
    return state


def quarter_disk_states(params: ModelParameters, diameter: float, cells: int, f: float, gamma: float,
                        kinds: tuple[str, ...] = KINDS) -> tuple[SpatialModel, dict[str, State]]:
    """The quarter-disk's states of `kinds` ("wall pair", "centre", "ring") at filling f (P1, cell size
    diameter/cells): (model, {kind: state}).

    "wall pair": the m = 2 branch point's half whose cluster sits at the corner on the x-axis, at its
    last crossing of f below f + SEARCH_ABOVE (`switched_state`). "centre" and "ring": Newton at fixed f from the 1D flat front (`forms.round_cluster.flat_front`)
    bent round, dense inside (a round cluster, as `forms.round_cluster.centred_cluster` enters it) or
    outside (a ring). Why not the m = 0 branch point's halves: on a disk of diameter 40 its ring half is a
    ring of order-one contrast only near the branch point; within 0.02 in f it breaks up into clusters
    along the arc and snakes (16 folds) before it turns into the centred cluster; its other half is the
    centred cluster, the same state as from the bent front."""
    unknown = [kind for kind in kinds if kind not in KINDS]
    if unknown:
        raise InputError(f"kinds {unknown} are not among {KINDS}")
    domain = Domain(2, "quarter-disk", diameter, None, cells, 1)
    states = {}
    if "wall pair" in kinds:
        model, states["wall pair"] = switched_state(params, domain, "m = 2, l = 1", f, gamma, "corner x")
    else:
        model = spatial_model(params, domain, f, gamma)
    round_kinds = [kind for kind in kinds if kind != "wall pair"]
    if round_kinds:
        front = flat_front(params, gamma)
        for kind in round_kinds:
            states[kind] = _bent_front_state(model, front, f, kind == "ring")
    return model, states


def half_disk_states(params: ModelParameters, diameter: float, cells: int, f: float, gamma: float,
                     kinds: tuple[str, ...] = KINDS) -> list[HalfDiskState]:
    """The half-disk's states of `kinds` at filling f, each built on the quarter-disk
    (`quarter_disk_states`), unfolded onto the half-disk of the same diameter and cell size, and analysed
    there (`analyse`)."""
    started = time.perf_counter()
    quarter, states = quarter_disk_states(params, diameter, cells, f, gamma, kinds)
    built = time.perf_counter() - started
    domain = Domain(2, "half-disk", diameter, None, cells, 1)
    result = []
    for kind in kinds:
        started = time.perf_counter()
        reduced = stability_record(quarter, states[kind])
        model, state, change = unfolded(quarter, states[kind], domain, f)
        states[kind].destroy()
        result.append(analyse(model, kind, state, change, {"quarter-disk": built, "unfold": time.perf_counter() - started},
                              reduced))
    return result


def stripes(params: ModelParameters, length: float, width: float, cells: int, f: float, gamma: float,
            copies: tuple[int, ...] = (2, 3)) -> list[HalfDiskState]:
    """Per n in `copies`, n stripe fronts on the rectangle [0, n length] x [0, width] at filling f: the
    one-front stripe of [0, length] x [0, width] (P1, `cells` along x; the first branch point's half, its
    cluster at a short wall, after its fold) mirrored n - 1 times (dofs copied) and analysed there."""
    if not copies or not all(isinstance(n, int) and n >= 2 for n in copies):
        raise InputError(f"copies = {copies!r} must be integers >= 2")
    started = time.perf_counter()
    domain = Domain(2, "rectangle", length, width, cells, 1)
    if math.pi / domain.rect_width <= 1.5 * math.pi / length:
        raise InputError(f"width {width:g} must be below 2/3 of the length {length:g}: the first mode must be the stripe's")
    model, (point,) = _mode_points(params, domain, gamma, ("(1, 0)",))
    try:
        (branch,) = ps.follow(model, point, (0.6, 0.97), stability=False, keep_states=True,
                              switch_settings=replace(ps.SWITCH, signs=(1,)))
    finally:
        point.destroy()
    try:
        state = ps.state_at(model, branch, f)
    finally:
        branch.destroy()
    built = time.perf_counter() - started
    result = []
    for n in copies:
        started = time.perf_counter()
        full, mirrored, change = unfolded(model, state, Domain(2, "rectangle", n * length, width, n * cells, 1), f)
        result.append(analyse(full, f"{n} stripes", mirrored, change,
                              {"rectangle": built, "unfold": time.perf_counter() - started},
                              stability_record(model, state) if n == copies[0] else None))
    state.destroy()
    return result
