"""The spatial bifurcation analysis as one library call: `branches(params, domain, settings)`.

The homogeneous state on a mesh is continued in f with the eigenvalues nearest zero at every
point; its branch points are located, classified and compared with the dispersion relation
(`forms.spatial.finite_size_spinodal`), and the phase-separated branches are switched onto at
the chosen ones and followed through their folds (`forms.phase_separated.follow`). The result
is plain data: `to_json` gives the `granular-bif branches` JSON, `forms.plots.branches` the
figures. With `out`, the run also streams its points (`branches.jsonl`, one file per switched
branch) and writes its fields for ParaView (`homogeneous.xdmf`, `branch_<i>.xdmf`).

    from forms.parameters import preset
    from forms.spatial import Domain
    from forms.branches import BranchesSettings, branches, to_json

    result = branches(preset("fig3"), Domain(1, "interval", 50.0, None, 200, 1),
                      BranchesSettings(f_start=0.78, f_stop=0.9, switch_low=0.6))
    [(bp.kind, bp.f, bp.f_analytic) for bp in result.branch_points]
    [(fold.branch, fold.f) for fold in result.folds]
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Union

import numpy as np

from bifurcation.errors import ConvergenceError, InputError
from forms.parameters import ModelParameters, ParameterError

if TYPE_CHECKING:  # forms.spatial loads dolfinx, which the command line imports only to run
    from forms.spatial import Domain

__all__ = ["BranchesSettings", "BranchesResult", "linear_solver", "SOLVERS", "HomogeneousPoint", "HomogeneousBranchPoint", "SwitchedFold",
           "SwitchedBranchResult", "branches", "to_json", "describe", "STREAM"]

log = logging.getLogger(__name__)
STREAM = "branches.jsonl"
SwitchAt = Union[None, str, tuple]
SOLVERS = ("auto", "direct", "iterative")
PARAMETERS = ("f", "gamma")
SYMBOLS = {"f": "f", "gamma": "Gamma"}  # in the progress lines and messages


@dataclass(frozen=True)
class BranchesSettings:
    """How `branches` runs; each setting is the command-line option of the same name.

    param             the continuation parameter: "f" (at the model's Gamma) or "gamma" (at fixed `f`)
    f_start, f_stop   with param "f": the homogeneous branch is continued in f from f_start to f_stop (0 < f < 1)
    f                 with param "gamma": the fixed filling fraction (0 < f < 1)
    gamma_start, gamma_stop   with param "gamma": the branch is continued in Gamma from gamma_start to
                      gamma_stop (both above the model's gamma1, which `branches` checks)
    step, max_steps   the largest arclength step (1e-6 to 0.2) and at most this many steps
    nev               eigenvalues computed nearest zero at every point (>= 1)
    switch            switch onto the phase-separated branches (False: the homogeneous branch only)
    switch_at         the branch points switched at, counted from 0 in the order they are found:
                      None (the first; on the whole disk the first axisymmetric one), "all", or indices
    switch_stop       the switched branches are followed in the continuation parameter up to switch_stop
                      (None: f = 0.97 with param "f", the top of the Gamma range with param "gamma")
    switch_low        and down to switch_low (None: the lower end of the homogeneous branch's range)
    solver            the corrector's bordered solves: "direct" (the whole bordered matrix factorised
                      by MUMPS), "iterative" (FGMRES on the whole bordered matrix, preconditioned by
                      block elimination with hypre BoomerAMG on J, with refinement: the "krylov"
                      strategy of `bifurcation.linear_solvers`), or "auto": direct while its
                      factorisation fits in memory, iterative beyond. The iterative corrector is the
                      faster on a homogeneous gas from about 1e5 unknowns (0.65 s against a floor of
                      0.52 s per Newton iteration at 100,457 P1 unknowns, where a direct one took
                      0.85 s on OpenBLAS: `studies.bench_scaling --unknowns 1e5 --strategies direct
                      krylov`; 3.71 s against 6.09 s at 1,002,110 on 2 ranks);
                      on cluster states, whose cores reach eps ~ 1e-40, BoomerAMG needs
                      some 56 FGMRES iterations per solve, and the direct one is the faster wherever
                      it fits
    """

    f_start: float = 0.5
    f_stop: float = 0.95
    step: float = 0.05
    max_steps: int = 1000
    nev: int = 6
    switch: bool = True
    switch_at: SwitchAt = None
    switch_stop: float | None = None
    switch_low: float | None = None
    solver: str = "auto"
    param: str = "f"
    f: float = 0.85
    gamma_start: float = 1.05
    gamma_stop: float = 0.8

    def __post_init__(self):
        if self.param not in PARAMETERS:
            raise InputError(f"--param {self.param!r} is not one of {', '.join(PARAMETERS)}")
        if self.param == "f":
            fillings = [("--f-start", self.f_start), ("--f-stop", self.f_stop)]
            fillings += [(option, value) for option, value in (("--switch-stop", self.switch_stop),
                                                               ("--switch-low", self.switch_low)) if value is not None]
        else:
            fillings = [("--f", self.f)]
            for option, value in (("--gamma-start", self.gamma_start), ("--gamma-stop", self.gamma_stop),
                                  ("--switch-stop", self.switch_stop), ("--switch-low", self.switch_low)):
                if value is not None and not (math.isfinite(value) and 0 < value <= 1e50):
                    raise InputError(f"{option} {value!r} is outside the allowed range: gamma1 < gamma <= 1e50")
        for option, value in fillings:
            if not 0 < value < 1:
                raise InputError(f"{option} {value!r} is outside the allowed range: 0 < f < 1")
        start, stop = self.bounds
        if start == stop:
            raise InputError(f"--{self.param}-start and --{self.param}-stop must differ")
        if self.switch_low is not None and self.switch_low >= self.switch_range[1]:
            raise InputError(f"--switch-low {self.switch_low!r} must lie below --switch-stop {self.switch_range[1]!r}")
        if not 1e-6 <= self.step <= 0.2:
            raise InputError(f"--step {self.step!r} is outside the allowed range: 1e-6 <= step <= 0.2")
        for option, value in (("--max-steps", self.max_steps), ("--nev", self.nev)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise InputError(f"{option} {value!r} is outside the allowed range: an integer >= 1")
        if self.solver not in SOLVERS:
            raise InputError(f"--solver {self.solver!r} is not one of {', '.join(SOLVERS)}")
        if self.switch_at is not None and self.switch_at != "all":
            indices = tuple(self.switch_at)
            if not indices or any(isinstance(i, bool) or not isinstance(i, int) or i < 0 for i in indices):
                raise InputError(f"--switch-at {self.switch_at!r} is not 'all' or a list of branch point indices >= 0")
            object.__setattr__(self, "switch_at", tuple(sorted(set(indices))))

    @property
    def bounds(self) -> tuple[float, float]:
        """(start, stop) of the homogeneous branch in the continuation parameter."""
        return (self.f_start, self.f_stop) if self.param == "f" else (self.gamma_start, self.gamma_stop)

    @property
    def switch_range(self) -> tuple[float, float]:
        """(low, high) of the switched branches in the continuation parameter, before each is widened
        to hold its branch point."""
        low = min(self.bounds) if self.switch_low is None else self.switch_low
        high = self.switch_stop if self.switch_stop is not None else (0.97 if self.param == "f" else max(self.bounds))
        return low, high

    @property
    def direction(self) -> int:
        start, stop = self.bounds
        return 1 if stop > start else -1


@dataclass(frozen=True)
class HomogeneousPoint:
    """An accepted point of the homogeneous branch."""

    f: float
    p: float
    n_unstable: int
    eigenvalues: tuple[float, ...]  # real parts of the eigenvalues nearest zero (> 0: growing)
    newton_iterations: int
    stability: dict  # the stability record of the point (n_unstable, count, eigenvalues_re, ...)
    observables: dict  # eps_min, eps_max: the smallest and largest zeta - 1 on the mesh
    newton_reason: str = "converged"  # or "stalled: ..." (accepted at the solve's round-off floor)
    newton_residual: float = 0.0  # the scaled residual Newton accepted
    gamma: float | None = None


@dataclass
class HomogeneousBranchPoint:
    """A branch point of the homogeneous branch, with the Neumann mode of the domain it is and where
    the dispersion relation puts it."""

    index: int  # in the order found, as --switch-at counts
    f: float
    p: float
    gamma: float
    kind: str  # pitchfork or branch_point
    k: float  # wavenumber of the first critical mode, from its Rayleigh quotient
    k_modes: list[float]
    multiplicity: int
    parameter_error: float | None  # None where too few located points estimate it
    quadratic_coefficient: float
    n_unstable_before: int
    n_unstable_after: int
    eigenvalues: list[float]
    eps_min: float
    mode: str  # the nearest Neumann mode of the domain
    k_exact: float
    multiplicity_exact: int
    f_analytic: float | None  # the dispersion relation's branch point of that mode (None: none below f = 1)
    modes: list = field(default_factory=list, repr=False)  # (dof coordinates, values) of each critical mode, rank 0
    # continued in Gamma: where the dispersion relation puts that mode's branch point at this f
    # (None: continued in f, or no root near the point)
    gamma_analytic: float | None = None

    def as_dict(self) -> dict:
        found = {"f": self.f, "p": self.p, "gamma": self.gamma, "kind": self.kind, "k": self.k, "k_modes": self.k_modes,
                 "multiplicity": self.multiplicity, "parameter_error": self.parameter_error,
                 "quadratic_coefficient": self.quadratic_coefficient, "n_unstable_before": self.n_unstable_before,
                 "n_unstable_after": self.n_unstable_after, "eigenvalues": self.eigenvalues, "eps_min": self.eps_min,
                 "mode": self.mode, "k_exact": self.k_exact, "multiplicity_exact": self.multiplicity_exact,
                 "f_analytic": self.f_analytic}
        if self.gamma_analytic is not None:
            found["gamma_analytic"] = self.gamma_analytic
        return found


@dataclass(frozen=True)
class SwitchedFold:
    """A fold of a switched branch: `branch` is its index among the followed switched branches."""

    f: float
    p: float
    branch: int
    gamma: float | None = None  # continued in Gamma: the fold's Gamma

    def as_dict(self) -> dict:
        found = {"kind": "fold", "f": self.f, "p": self.p, "branch": self.branch, "multiplicity": 1, "k": None}
        if self.gamma is not None:
            found["gamma"] = self.gamma
        return found


@dataclass
class SwitchedBranchResult:
    """One switch attempt: `record` is its JSON record (per point f, p, eps_min, f_gas, n_unstable,
    and from_branch_point, direction, sign, folds, stability_changes, ...; a branch point refused or
    a branch that could not be entered has its error only); `profiles` (f, dof coordinates,
    zeta - 1) at up to 8 points (1D) or 4 (2D), rank 0."""

    record: dict
    profiles: list = field(default_factory=list, repr=False)

    @property
    def followed(self) -> bool:
        return "f" in self.record


@dataclass
class BranchesResult:
    """What `branches` found. `branch_points` are the homogeneous branch's own; `folds` those of the
    switched branches, each naming its branch (an index into `followed`)."""

    params: ModelParameters
    domain: Domain
    settings: BranchesSettings
    homogeneous: list[HomogeneousPoint]
    branch_points: list[HomogeneousBranchPoint]
    folds: list[SwitchedFold]
    switched: list[SwitchedBranchResult]
    stop_reason: str
    counts: dict
    timing: dict  # seconds: setup_s, assembly_s, factorisation_s, solves_s, eigen_s, python_s, ..., total_s
    resolution: dict  # k_max, where, and the cells per shortest unstable wavelength
    binodal: dict | None  # the area rule's P* and f_gas at this Gamma
    unknowns: int
    ranks: int
    out: Path | None = None
    fields: dict = field(default_factory=dict)  # field file -> what its XDMF "time" is

    @property
    def followed(self) -> list[SwitchedBranchResult]:
        """The switched branches that have points."""
        return [b for b in self.switched if b.followed]


def branches(params: ModelParameters, domain: Domain, settings: BranchesSettings = BranchesSettings(), *,
             out: Path | str | None = None, checkpoint=None,
             on_point: Callable | None = None, comm=None) -> BranchesResult:
    """The homogeneous branch of the spatial model on `domain`, its branch points and the switched
    branches; returns a BranchesResult.

    The branch is continued in settings.param: f at the model's Gamma, or Gamma at the fixed
    settings.f (the switched branches then in Gamma too).
    out: a folder for the point streams and the XDMF fields (None: nothing is written).
    checkpoint: a `bifurcation.checkpoint.Checkpoint` saved at every point of the homogeneous branch
    (resumed from when it exists). on_point(point): called at every accepted point of the
    homogeneous branch (a `bifurcation.continuation.Point`), after the progress line is logged.
    Raises InputError for a bad model parameter (naming its option), ConvergenceError where the
    homogeneous branch cannot be continued; a switched branch that fails keeps its error in its record.
    """
    from mpi4py import MPI

    from bifurcation.continuation import ContinuationSettings, continuation
    from bifurcation.eigen import StabilitySettings, StabilitySolver
    from forms.spatial import spatial_model

    comm = MPI.COMM_WORLD if comm is None else comm
    out = None if out is None else Path(out)
    started = time.perf_counter()
    name, (start, stop) = settings.param, settings.bounds
    _check_gamma_range(params, settings)
    _check_resolution(params, domain, settings)
    try:
        model = spatial_model(params, domain, *((start, params.gamma) if name == "f" else (settings.f, start)), comm=comm)
    except ParameterError as error:
        raise InputError(error.for_option(f"--{error.name}")) from None
    problem = model.problem
    symbol = SYMBOLS[name]
    log.info("%s, %d cells, P%d: %d unknowns on %d rank(s); homogeneous branch from %s = %g to %g%s",
             describe(domain), domain.cells, domain.degree, problem.size() + 1, comm.size, symbol, start, stop,
             "" if name == "f" else f" at f = {settings.f:g}")
    resolution = _resolution(params, domain, settings)
    solves = linear_solver(settings, domain, comm)
    log.info("bordered solves: %s", solves.strategy)
    eigen_solves = linear_solver(settings, domain, comm, eigen=True)
    solver = StabilitySolver(problem, StabilitySettings(nev=settings.nev, linear_solver=eigen_solves))
    # the parameter is the time of the homogeneous series where it increases along the run; else the arclength
    clock = name if settings.direction > 0 else "arclength"
    fields = {}
    series = None
    if out is not None:
        from bifurcation.fields import FieldSeries

        series = FieldSeries(out / "homogeneous.xdmf", model.mesh, {"zeta": model.zeta_expression()}, time=clock,
                             constants=(name,))
        fields["homogeneous.xdmf"] = {"time": clock, "fields": ["zeta", name, "mode_<i>_<j>"]}
    times = []

    def accepted(system, point, state):
        value = point.parameters[name]
        times.append(value if clock == name else (times[-1] if times else 0.0) + abs(point.step))
        if series is not None:
            series.write(times[-1], {name: value})
        log.info("%s = %.10f  p = %.8g  unstable %d  (%d Newton iterations)", symbol, value, point.functionals["p"],
                 point.stability["n_unstable"], point.newton_iterations)
        if on_point is not None:
            on_point(point)

    continuation_settings = ContinuationSettings(step=min(settings.step, 0.02), max_step=settings.step,
                                                 max_steps=settings.max_steps, direction=settings.direction,
                                                 linear_solver=solves)
    setup = time.perf_counter() - started
    branch = continuation(problem, name, (start, stop), continuation_settings, stability=solver,
                          stream=None if out is None else out / STREAM, on_point=accepted, keep_event_states=True,
                          checkpoint=checkpoint)
    homogeneous = [HomogeneousPoint(p.parameters["f"], p.functionals["p"], p.stability["n_unstable"],
                                    tuple(p.stability["eigenvalues_re"]), p.newton_iterations, p.stability,
                                    p.observables, p.newton_reason, p.newton_residual, p.parameters["gamma"])
                   for p in branch.points]
    neumann = domain.neumann_modes(max(8, 2 * len(branch.branch_points)))
    points = [_branch_point(model, index, bp, neumann) for index, bp in enumerate(branch.branch_points)]
    if series is not None:
        _write_modes(series, problem, branch, times, clock)
        series.close()
    solver.destroy()
    switched_started = time.perf_counter()
    switched, folds = _switched_branches(settings, model, branch, points, out, fields, checkpoint, solves,
                                         eigen_solves)
    switched_seconds = time.perf_counter() - switched_started
    for bp in branch.branch_points:
        bp.destroy()
    timing = {"setup_s": setup, **_split(branch.seconds), "switched_branches_s": switched_seconds}
    followed = [b.record["timing"] for b in switched if b.followed]
    timing["switched"] = {key: sum(t[key] for t in followed) for key in followed[0]} if followed else None
    timing["total_s"] = time.perf_counter() - started
    binodal = _binodal(params) if name == "f" else _binodal_at_filling(params, settings.f)
    return BranchesResult(params, domain, settings, homogeneous, points, folds, switched, branch.stop_reason,
                          branch.counts, timing, resolution, binodal, problem.size() + 1, comm.size, out,
                          fields)


def _check_gamma_range(params, settings: BranchesSettings) -> None:
    """InputError, naming the option, for a Gamma of the run at or below the model's gamma1."""
    if settings.param != "gamma":
        return
    for option, value in (("--gamma-start", settings.gamma_start), ("--gamma-stop", settings.gamma_stop),
                          ("--switch-low", settings.switch_low), ("--switch-stop", settings.switch_stop)):
        if value is not None and not value > params.gamma1:
            raise InputError(f"{option} {value!r} is outside the allowed range: gamma > gamma1 = {params.gamma1!r}")


def _branch_point(model, index: int, bp, neumann: list) -> HomogeneousBranchPoint:
    """The engine's branch point as the model sees it: its modes' wavenumbers, the nearest Neumann
    mode of the domain, and where the dispersion relation F k^2 + dPhi/dzeta = 0 puts that mode's
    branch point (no mesh: the 0D closures): f at the point's Gamma, and, continued in Gamma,
    Gamma at the point's f."""
    from forms.spatial import finite_size_spinodal, mode_wavenumber

    ks = [mode_wavenumber(model, mode.u) for mode in bp.modes]
    k_exact, multiplicity, label = min(neumann, key=lambda mode: abs(mode[0] - ks[0]))
    record = bp.record
    f = bp.value if bp.parameter == "f" else record["parameters"]["f"]
    gamma = record["parameters"]["gamma"]
    try:
        f_analytic = finite_size_spinodal(model.params, k_exact, gamma)
    except InputError:
        f_analytic = None
    gamma_analytic = None if bp.parameter == "f" else _gamma_of_mode(model.params, k_exact, f, gamma)
    return HomogeneousBranchPoint(
        index, f, record["functionals"]["p"], gamma, bp.kind, ks[0], ks,
        bp.multiplicity, record["parameter_error"], bp.quadratic_coefficient, bp.count_before, bp.count_after,
        [float(v.real) for v in bp.eigenvalues], record["observables"]["eps_min"], label, k_exact, multiplicity,
        f_analytic, [model.gather_field(mode.u)[:2] for mode in bp.modes], gamma_analytic)


def _gamma_of_mode(params, k: float, f: float, near: float) -> float | None:
    """The Gamma nearest `near` where the mode of wavenumber k is marginal at filling f (F k^2 +
    dPhi/dzeta = 0, 0D closures), bracketed by widening steps about `near`; None if no sign change
    lies within 0.1 of it."""
    from scipy.optimize import brentq

    from forms.spatial import marginal_k2

    def excess(gamma):
        return float(marginal_k2(params, f, gamma)) - k**2

    floor = params.gamma1 + 1e-9 * max(1.0, abs(params.gamma1))
    centre = excess(near)
    for width in 1e-6 * 2.0 ** np.arange(17):
        for side in (near - width, near + width):
            if side > floor and excess(side) * centre <= 0:
                lo, hi = sorted((near, side))
                return brentq(excess, lo, hi, xtol=1e-14, rtol=4 * np.finfo(float).eps)
    return None


def _write_modes(series, problem, branch, times: list[float], clock: str) -> None:
    """The critical modes as `mode_<i>_<j>`, at the time of their branch point (its parameter, or the
    arclength of the point before it)."""
    from dolfinx import fem

    from bifurcation import _compat

    for index, bp in enumerate(branch.branch_points):
        at = bp.value if clock != "arclength" else (times[bp.index] if 0 <= bp.index < len(times) else 0.0)
        for j, mode in enumerate(bp.modes):
            function = fem.Function(problem.u.function_space)
            mode.u.copy(_compat.petsc_vector(function))
            _compat.scatter_forward(function)
            series.write_function(function, f"mode_{index}_{j}", at)


def _split(seconds: dict) -> dict:
    """A continuation's wall time by what it was spent on (the rest is Python: the loop, tests, output)."""
    split = {"assembly_s": seconds.get("assemble", 0.0) + seconds.get("eigen_assemble", 0.0),
             "factorisation_s": seconds.get("factor", 0.0), "solves_s": seconds.get("solve", 0.0),
             "eigen_s": seconds.get("eigen_eigen", 0.0), "continuation_s": seconds.get("total", 0.0)}
    split["python_s"] = split["continuation_s"] - sum(split[k] for k in ("assembly_s", "factorisation_s", "solves_s", "eigen_s"))
    return split


def _binodal(params) -> dict | None:
    """P* and f_gas of the area rule at this Gamma (the reference of the phase-separated branches)."""
    from forms.area_rule import binodal

    result = binodal(params, params.gamma)
    P, f_gas = float(result.P[0]), float(result.f_gas[0])
    return None if not np.isfinite(P) else {"P": P, "f_gas": f_gas}


def _binodal_at_filling(params, f: float) -> dict | None:
    """The area rule's coexistence whose gas is at filling f, for a run in Gamma at fixed f: its Gamma
    (where f_gas(Gamma) = f, the bulk's fold in Gamma), P* and f_gas; None where no binodal reaches f."""
    from scipy.optimize import brentq

    from forms.area_rule import binodal

    gas = lambda gamma: float(binodal(params, gamma).f_gas[0])
    grid = params.gamma1 + np.geomspace(1e-4, 4.0, 200)
    values = binodal(params, grid).f_gas  # vectorised: one call, 20x faster than one per grid value
    # f_gas rises with Gamma up to the critical point, beyond which there is no coexistence (NaN)
    crossing = np.flatnonzero(np.isfinite(values[:-1]) & np.isfinite(values[1:]) & ((values[:-1] - f) * (values[1:] - f) <= 0))
    if not crossing.size:
        return None
    i = int(crossing[0])
    gamma = brentq(lambda g: gas(g) - f, grid[i], grid[i + 1], xtol=1e-13)
    return {"gamma": gamma, "P": float(binodal(params, gamma).P[0]), "f_gas": f}


def _switchable(domain, point: HomogeneousBranchPoint) -> str | None:
    """Why switching at this branch point is refused, or None."""
    if domain.shape == "disk" and not point.mode.startswith("m = 0,"):
        return ("on the whole disk its branches are circles of rotated copies (a zero eigenvalue all along "
                "them); follow them on --domain half-disk")
    return None


def _chosen(settings: BranchesSettings, model, points: list[HomogeneousBranchPoint]) -> list[int]:
    """The indices of the branch points to switch at."""
    if settings.switch_at is None:
        first = next((point.index for point in points if _switchable(model.domain, point) is None), 0)
        if first == 0 and points[0].n_unstable_before > 0:
            # the homogeneous state was unstable from the start: the lower modes' branch points lie
            # below f_start, and the one switched at is a higher mode's (several clusters)
            log.warning("the first branch point found (mode %s) has %d unstable mode(s) before it: --%s-start %g lies "
                        "beyond the branch points of the lower modes; start %s to switch at the first mode",
                        points[0].mode, points[0].n_unstable_before, settings.param, settings.bounds[0],
                        "lower" if settings.direction > 0 else "higher")
        return [first]
    if settings.switch_at == "all":
        return list(range(len(points)))
    missing = [i for i in settings.switch_at if i >= len(points)]
    if missing:
        log.warning("--switch-at %s: the homogeneous branch has %d branch point(s) (0 to %d); skipped",
                    ",".join(map(str, missing)), len(points), len(points) - 1)
    return [i for i in settings.switch_at if i < len(points)]


def _switched_branches(settings: BranchesSettings, model, branch, points: list[HomogeneousBranchPoint], out,
                       fields: dict, checkpoint=None, solves=None,
                       eigen_solves=None) -> tuple[list[SwitchedBranchResult], list[SwitchedFold]]:
    """Switch at the chosen branch points and follow every new branch; their results and their folds.
    With the homogeneous branch's `checkpoint`, each switched branch checkpoints below it (and
    resumes from there)."""
    if not settings.switch or not points:
        return [], []
    from dataclasses import replace

    from forms.phase_separated import CONTINUATION, STABILITY, follow

    continued = CONTINUATION if solves is None else replace(CONTINUATION, linear_solver=solves)
    stability = STABILITY if eigen_solves is None else replace(STABILITY, linear_solver=eigen_solves)

    results, folds = [], []
    for at in _chosen(settings, model, points):
        point, entry = branch.branch_points[at], points[at]
        refused = _switchable(model.domain, entry) or (
            "it was restored from a checkpoint without its state (run again without --resume to switch)"
            if point.state is None else None)
        if refused:
            log.warning("no switching at branch point %d (%s = %.10f, mode %s): %s", at, SYMBOLS[settings.param],
                        point.value, entry.mode, refused)
            results.append(SwitchedBranchResult({"error": f"not switched: {refused}", "from_branch_point": at}))
            continue
        low, high = settings.switch_range
        low, high = min(low, point.value), max(high, point.value)
        symbol = SYMBOLS[settings.param]
        log.info("switching at branch point %d, the %s at %s = %.10f (mode %s), onto the phase-separated branches "
                 "(%s from %g to %g)", at, point.kind, symbol, point.value, entry.mode, symbol, low, high)
        stream = None if out is None else str(out / f"switched_{at}_{{mode}}_{{sign}}.jsonl")
        try:
            checkpoints = None if checkpoint is None else (
                lambda direction, sign, at=at: checkpoint.child(f"switched_{at}_{direction}_{'plus' if sign > 0 else 'minus'}"))
            followed = follow(model, point, (low, high), continued, keep_states=True, stream=stream,
                              checkpoints=checkpoints, stability_settings=stability)
        except ConvergenceError as error:
            # the homogeneous branch and its branch points stand; the failure is reported, not hidden
            log.warning("switching failed: %s", error)
            results.append(SwitchedBranchResult({"error": str(error), "from_branch_point": at}))
            continue
        for phase in followed:
            if not phase.rows:
                results.append(SwitchedBranchResult({"error": phase.switched.error, "from_branch_point": at,
                                                     "direction": phase.switched.mode, "sign": phase.switched.sign}))
                phase.destroy()
                continue
            index = sum(result.followed for result in results)  # its index among the followed branches
            record = _record(phase, at, settings.param)
            _unturned(settings, entry, phase, record, index, (low, high))
            folds.extend(SwitchedFold(fold["f"], fold["p"], index, fold.get("gamma")) for fold in phase.folds)
            profiles, clock = _profiles(model, phase, out, index, settings.param)
            if clock is not None:
                fields[f"branch_{index}.xdmf"] = {"time": clock, "fields": ["zeta", settings.param]}
            results.append(SwitchedBranchResult(record, profiles))
            phase.destroy()
    return results, folds


def _unturned(settings: BranchesSettings, entry: HomogeneousBranchPoint, phase, record: dict, index: int,
              bounds: tuple[float, float]) -> None:
    """Warn where a switched branch left its branch point towards the side on which the homogeneous
    state is stable (a subcritical branch) and reached the bound there without turning at a fold."""
    more_unstable = 1 if entry.n_unstable_after > entry.n_unstable_before else -1
    towards_stable = -settings.direction * more_unstable
    if phase.switched.leaves != towards_stable or phase.folds:
        return
    values, symbol = record[settings.param], SYMBOLS[settings.param]
    if towards_stable < 0 and min(values) <= bounds[0]:
        log.warning("switched branch %d left its branch point backwards and reached %s = %g without turning: "
                    "its fold lies lower (lower --switch-low)", index, symbol, bounds[0])
    elif towards_stable > 0 and max(values) >= bounds[1]:
        log.warning("switched branch %d left its branch point forwards and reached %s = %g without turning: "
                    "its fold lies higher (raise --switch-stop)", index, symbol, bounds[1])


def _record(phase, at: int, param: str = "f") -> dict:
    """The JSON record of a followed switched branch (continued in Gamma: with its Gamma per point)."""
    record = phase.as_record()
    for attempt in record["attempts"]:  # a failed attempt has no departure
        if not math.isfinite(attempt["departure"]):
            attempt["departure"] = None
    rows = record.pop("points")
    if param != "f":
        record[param] = [point.parameters[param] for point in phase.branch.points]
    record.update({key: [row[key] for row in rows] for key in ("f", "p", "eps_min", "f_gas", "n_unstable", "marginal",
                                                                "floor", "newton_reason", "newton_residual")})
    record["from_branch_point"] = at
    record["timing"] = _split(phase.branch.seconds)
    record["newton_iterations"] = sum(accepted.newton_iterations for accepted in phase.branch.points)
    record["counts"] = dict(phase.branch.counts)
    return record


def _profiles(model, phase, out, index: int, param: str = "f") -> tuple[list, str | None]:
    """(the parameter, x, zeta - 1) at up to 8 points (1D) or 4 (2D) along the branch for the plots,
    and with `out` every point's zeta (and the parameter `param`, f or gamma) in branch_<index>.xdmf;
    returns (profiles, what the file's time is).

    The time is the parameter where it increases along the whole branch; the arclength from its
    first point where it turns (at a fold), so that it always increases."""
    from bifurcation import _compat

    problem = model.problem
    f = np.array([point.parameters[param] for point in phase.branch.points])
    clock, times = param, f
    if not np.all(np.diff(f) > 0):
        clock, times = "arclength", np.concatenate([[0.0], np.cumsum([abs(p.step) for p in phase.branch.points[1:]])])
    series = None
    if out is not None:
        from bifurcation.fields import FieldSeries

        series = FieldSeries(out / f"branch_{index}.xdmf", model.mesh, {"zeta": model.zeta_expression()}, time=clock,
                             constants=(param,))
    picks = set(np.linspace(0, len(phase.states) - 1, 8 if model.domain.dim == 1 else 4).round().astype(int).tolist())
    shown = []
    for i, state in enumerate(phase.states):
        if series is None and i not in picks:
            continue
        state.u.copy(_compat.petsc_vector(problem.u))
        _compat.scatter_forward(problem.u)
        if series is not None:
            series.write(float(times[i]), {param: float(f[i])})
        if i in picks:
            x, u, _ = model.gather_field(state.u)
            shown.append((state.p, x, np.exp(u) if model.unknown == "log" else u - 1.0))  # zeta - 1, exact
    if series is not None:
        series.close()
    return shown, None if series is None else clock


CELLS_PER_WAVELENGTH = 10  # fewer, and P1's k^2 of a mode is off by more than 3 % ((k h)^2/12)


def linear_solver(settings: BranchesSettings, domain: Domain, comm=None, eigen: bool = False):
    """The `bifurcation.linear_solvers.LinearSolverSettings` that settings.solver names on `domain`
    for the corrector, or with `eigen` for the eigen-analysis's shift-and-invert. That one is
    iterative only where a factorisation cannot fit in memory, whatever --solver says: shift-and-
    invert applies its inverse some 40 times per point, where a factorisation pays once (a 1D run,
    L = 50, 200 cells, f from 0.78 to 0.86 with its switched branches, beside the iterative
    corrector: 18 s with a direct eigen-analysis, 207 s with an iterative one at a higher load,
    the same branch points, folds and counts). Iterative, both are krylov: an eigen-solve (nev = 6)
    of the 2D gas at 100,457 unknowns took 13.7 s with it, and 21.2 s with its former field split,
    which in turn had taken 16.9 s against bordering's 33 s; a Newton iteration took 4.11 s
    against bordering's 7.82 s at 1,002,110 unknowns on 2 ranks (`studies.bench_scaling
    --strategies bordering krylov`). On the 1D run above krylov never fell back to the direct
    solver, where bordering did 13 times."""
    from bifurcation.linear_solvers import LinearSolverSettings
    from bifurcation.resources import memory_on_this_node

    choice = "auto" if eigen else settings.solver
    if choice == "auto":
        need, have = memory_on_this_node(domain.estimated_unknowns(), domain.nonzeros_per_row, comm)
        choice = "iterative" if have is not None and need > have else "direct"
    return LinearSolverSettings("krylov" if choice == "iterative" else "direct")


def _marginal(params, settings: BranchesSettings) -> Callable:
    """k^2 of the marginal mode along the run, as a function of the continued parameter's values
    (the dispersion relation: -dPhi/dzeta / F, 0D closures); +inf where the state has no finite value."""
    from forms.spatial import marginal_k2

    def k2(values):
        values = np.asarray(values, dtype=float)
        found = marginal_k2(params, values) if settings.param == "f" else marginal_k2(params, settings.f, values)
        found = np.asarray(found, dtype=float)
        return np.where(np.isfinite(found), found, np.inf)
    return k2


def _check_resolution(params, domain: Domain, settings: BranchesSettings) -> None:
    """Stop before anything is computed where the homogeneous gas turns unstable, within the run's
    range, to wavelengths shorter than CELLS_PER_WAVELENGTH cells: branch points found there would be
    the mesh's, not the model's (near Gamma_1 the unstable band reaches wavelengths of a hundredth of a
    particle diameter). ConvergenceError naming the parameter value up to which the mesh resolves the run."""
    from scipy.optimize import brentq

    h = domain.length / domain.cells / domain.degree
    k_resolved = 2 * math.pi / (CELLS_PER_WAVELENGTH * h)
    k2 = _marginal(params, settings)
    (start, stop), name = settings.bounds, settings.param
    values = np.linspace(start, stop, 2000)
    excess = k2(values) - k_resolved**2
    beyond = np.flatnonzero(excess > 0)
    if not beyond.size:
        return
    first = int(beyond[0])
    limit = start if first == 0 else brentq(lambda x: float(k2(x)) - k_resolved**2, values[first - 1], values[first],
                                            xtol=1e-12)
    k_max = math.sqrt(float(np.max(k2(values))))
    shortest = 2 * math.pi / k_max
    cells = CELLS_PER_WAVELENGTH * k_max * domain.length / (2 * math.pi * domain.degree)
    symbol = SYMBOLS[name]
    where = (f"already at --{name}-start {start:g}" if first == 0
             else f"beyond {symbol} = {limit:.10g} (stop there with --{name}-stop {limit:.10g})")
    fixed = f"Gamma = {params.gamma:g}" if name == "f" else f"f = {settings.f:g}"
    needs = f"which needs --cells {math.ceil(cells)}" if cells <= 10**7 else "which no mesh of --cells <= 1e7 resolves"
    raise ConvergenceError(
        f"--cells {domain.cells} (P{domain.degree}) resolves unstable wavelengths down to {2 * math.pi / k_resolved:.4g} "
        f"({CELLS_PER_WAVELENGTH} cells each); at {fixed} the homogeneous gas turns unstable to shorter "
        f"ones {where}, down to {shortest:.4g} by {symbol} = {stop:g}, {needs}")


def _resolution(params, domain, settings: BranchesSettings) -> dict:
    """The shortest wavelength that turns unstable within the run's range, 2 pi/k_max with
    k_max^2 = max(-dPhi/dzeta / F) (the dispersion relation), where (`f`, or with a run in Gamma
    `gamma`), and how many cells resolve it."""
    values = np.linspace(min(settings.bounds), max(settings.bounds), 200)
    k2 = _marginal(params, settings)(values)
    i = int(np.argmax(k2))
    k_max = math.sqrt(max(float(k2[i]), (math.pi / domain.length) ** 2))
    h = domain.length / domain.cells / domain.degree
    return {"k_max": k_max, settings.param: float(values[i]), "cells_per_wavelength": 2 * math.pi / (k_max * h)}


def describe(domain: Domain) -> str:
    """The domain in words: 'interval of length 50', 'rectangle 20 x 12', 'half-disk of diameter 20'."""
    if domain.shape == "interval":
        return f"interval of length {domain.length:g}"
    if domain.shape == "rectangle":
        return f"rectangle {domain.length:g} x {domain.rect_width:g}"
    return f"{domain.shape} of diameter {domain.length:g}"


def to_json(result: BranchesResult, preset: str | None = None) -> dict:
    """The `granular-bif branches` JSON of a result: homogeneous, bifurcations (the homogeneous
    branch's branch points, then the switched branches' folds as kind `fold`), branches, binodal,
    domain, neumann_modes, resolution, stop_reason, counts, timing, preset, params, stream, fields.
    Continued in Gamma: also `param` ("gamma"), and Gamma per point of `homogeneous` and of each
    branch, at each fold, and `gamma_analytic` at each branch point."""
    h = result.homogeneous
    domain = result.domain
    data = {
        "homogeneous": {"f": [p.f for p in h], "p": [p.p for p in h], "n_unstable": [p.n_unstable for p in h],
                        "count": [p.stability["count"] for p in h], "eigenvalues": [list(p.eigenvalues) for p in h],
                        "newton_iterations": [p.newton_iterations for p in h],
                        "marginal": [p.stability.get("marginal") for p in h],
                        "floor": [p.stability.get("floor") for p in h],
                        "newton_reason": [p.newton_reason for p in h], "newton_residual": [p.newton_residual for p in h]},
        "bifurcations": [*(bp.as_dict() for bp in result.branch_points), *(fold.as_dict() for fold in result.folds)],
        "branches": [b.record for b in result.switched],
        "binodal": result.binodal,
        "domain": {"dim": domain.dim, "shape": domain.shape, "length": domain.length,
                   "width": domain.rect_width if domain.shape == "rectangle" else None, "cells": domain.cells,
                   "degree": domain.degree, "unknowns": result.unknowns, "ranks": result.ranks},
        "neumann_modes": [{"k": k, "multiplicity": mult, "mode": label} for k, mult, label in domain.neumann_modes(6)],
        "resolution": result.resolution, "stop_reason": result.stop_reason, "counts": result.counts,
        "timing": result.timing, "preset": preset, "params": result.params.as_dict(),
        "stream": None if result.out is None else str(result.out / STREAM),
        "fields": result.fields,
    }
    if result.settings.param != "f":
        data["param"] = result.settings.param
        data["homogeneous"] = {"gamma": [p.gamma for p in h], **data["homogeneous"]}
    return data
