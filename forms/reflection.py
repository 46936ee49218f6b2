"""Multi-front states of the 1D spatial model by reflection.

A steady state on [0, l] with no-flux walls, mirrored about x = l, is a steady state on [0, 2 l]:
the walls' no-flux condition is the mirror symmetry, and the mass constraint (a mean) and the
pressure are unchanged. Mirrored n - 1 times, a one-front state on [0, l] is a mode-n state on
[0, n l] with n fronts. Such states have Morse index n - 1, but the unstable eigenvalues come from
the fronts' interaction through the gas between them and are of order exp(-d/xi) (d the gas
layer's width, xi = `forms.phase_separated.gas_decay_length`): their branches are nearly
singular everywhere, so they are built here from the well-conditioned one-front state and only
their stability is analysed on the full domain.

`mirrored` carries the state over: the full mesh has n times the cells of the same degree, so
that its dofs are the images of the source's (nodal values copied, exact); `two_front_state`
builds the one-cluster state on [0, L/2] (`forms.phase_separated.cluster_state`) and mirrors it.
"""
from __future__ import annotations

import numpy as np
from petsc4py import PETSc

from bifurcation.errors import ConvergenceError, InputError
from bifurcation.newton import State
from forms.phase_separated import cluster_state, gathered_profile, solve_at
from forms.spatial import Domain, SpatialModel, spatial_model

__all__ = ["Unfolding", "mirrored", "two_front_state"]


def mirror_coordinates(x: np.ndarray, length: float, copies: int, flip: bool) -> np.ndarray:
    """The point of [0, length] whose state x of [0, copies * length] repeats: the source itself on
    the first copy (its reverse with `flip`), mirrored on every other."""
    cell = np.clip(np.floor(x / length), 0, copies - 1)
    local = x - cell * length
    reverse = (cell % 2 == 1) != flip
    return np.where(reverse, length - local, local)


class Unfolding:
    """The map of states of `source` (1D interval [0, l]) onto `target` ([0, copies * l], copies x
    the cells of the same degree): `mirror_coordinates` at the target's dofs, matched once with the
    source's dofs; calling it on a source State returns the target's State (nodal values copied,
    exact). Raises ConvergenceError where a target dof has no image among the source's."""

    def __init__(self, source: SpatialModel, target: SpatialModel, copies: int, flip: bool):
        self.source, self.target = source, target
        length = source.domain.length
        xs, _ = gathered_profile(source, source.problem.x)
        V = target.problem.u.function_space
        self.owned = V.dofmap.index_map.size_local
        image = mirror_coordinates(V.tabulate_dof_coordinates()[:self.owned, 0], length, copies, flip)
        nearest = np.clip(np.searchsorted(xs, image), 1, len(xs) - 1)
        nearest = np.where(np.abs(xs[nearest - 1] - image) < np.abs(xs[nearest] - image), nearest - 1, nearest)
        mismatch = float(np.max(np.abs(xs[nearest] - image), initial=0.0))
        if mismatch > 1e-9 * length:  # a dof without an image among the source's: meshes do not match
            raise ConvergenceError(f"mirrored dofs miss the source's by {mismatch:.3g}")
        self.nearest = nearest

    def __call__(self, state: State) -> State:
        _, us = gathered_profile(self.source, state.u)
        u = self.target.problem.x.duplicate()
        u.getArray()[:self.owned] = us[self.nearest]
        u.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        return State(u, state.s.copy(), state.p)


def mirrored(source: SpatialModel, state: State, copies: int = 2, flip: bool = False) -> tuple[SpatialModel, State]:
    """The state of `source` (1D interval [0, l]) mirrored onto [0, copies * l]: returns the new
    model (copies x the cells, the same degree, parameters, unknown and mass; loaded with the
    state) and the state. `flip` starts with the mirror image: a cluster at the source's wall x = l
    (where `forms.phase_separated.cluster_state` puts it) becomes one at each wall of two copies
    instead of one in their centre."""
    domain = source.domain
    if domain.dim != 1 or domain.shape != "interval":
        raise InputError(f"mirrored needs a 1D interval, got {domain.dim}D {domain.shape!r}")
    if not (isinstance(copies, int) and copies >= 2):
        raise InputError(f"copies = {copies!r} must be an integer >= 2")
    problem = source.problem
    f, gamma = problem.get_parameter("f"), problem.get_parameter("gamma")
    target_domain = Domain(1, "interval", copies * domain.length, None, copies * domain.cells, domain.degree)
    target = spatial_model(source.params, target_domain, f, gamma, unknown=source.unknown, mass=source.mass_kind,
                           comm=source.mesh.comm)
    result = Unfolding(source, target, copies, flip)(state)
    target.problem.x.getArray()[:] = result.u.getArray(readonly=True)
    target.problem.set_scalars(state.s)
    return target, result


MIRROR_NEWTON = {"max_iterations": 3, "step_tolerance": 1e-12}


def two_front_state(params, length: float, f: float, gamma: float, cells_per_diameter: int = 4,
                    flip: bool = False) -> tuple[SpatialModel, State]:
    """The two-front state at filling f on [0, length]: the stable one-cluster state of [0, length/2]
    mirrored (one cluster in the centre with gas at both walls; with `flip` a cluster at each wall
    and the gas between them), corrected by Newton at
    fixed f on the full domain. Returns (model, state), the state loaded.

    The mirrored state is a steady state of the full domain already: Newton must converge within
    MIRROR_NEWTON's 3 iterations (else ConvergenceError), which checks the reflection."""
    half, branch, state = cluster_state(params, length / 2, f, gamma, cells_per_diameter)
    try:
        model, guess = mirrored(half, state, 2, flip)
    finally:
        branch.destroy()
        state.destroy()
    try:
        return model, solve_at(model, guess, f, MIRROR_NEWTON)
    finally:
        guess.destroy()
