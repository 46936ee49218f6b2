"""The `branches` subcommand: the spatial problem on a mesh, its homogeneous branch continued in f,
the spectrum along it, and its branch points (the finite-size spinodal and the modes after it)."""
from __future__ import annotations

import argparse
import logging
import math
import time
from pathlib import Path

import numpy as np

from bifurcation.checkpoint import add_resume_argument, command_signature, for_command
from bifurcation.cli import Command, Report, count, number
from bifurcation.errors import ConvergenceError, InputError
from forms.commands.granular import add_model_options, model_from_args
from forms.parameters import ParameterError

__all__ = ["COMMANDS"]

log = logging.getLogger(__name__)
STREAM = "branches.jsonl"


def _arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("domain and discretisation")
    group.add_argument("--dim", type=int, choices=(1, 2), default=1, help="1: an interval; 2: a rectangle or a disk (default 1)")
    group.add_argument("--domain", choices=("rectangle", "disk", "half-disk", "quarter-disk"), default="rectangle",
                       help="the 2D domain (default rectangle; ignored in 1D). half-disk: the disk's states "
                            "symmetric about a diameter, where a cluster at the wall is one state rather than a "
                            "circle of rotated copies")
    group.add_argument("--length", type=number("0 < L <= 1e7"), metavar="L",
                       help="interval length, rectangle side or disk diameter, in particle diameters (default 100 in 1D, 20 in 2D)")
    group.add_argument("--width", type=number("0 < W <= 1e7"), metavar="W",
                       help="the rectangle's other side (default 0.6 L, so that its first modes are simple)")
    group.add_argument("--cells", type=count(1), metavar="N",
                       help="cells along the length (the disk: cell size L/N; default 4 per diameter in 1D, 2 in 2D)")
    group.add_argument("--degree", type=int, choices=(1, 2), default=1, help="Lagrange degree (default 1)")
    group = parser.add_argument_group("continuation")
    group.add_argument("--f-start", type=number("0 < f < 1"), default=0.5, metavar="F", help="first f (default 0.5)")
    group.add_argument("--f-stop", type=number("0 < f < 1"), default=0.95, metavar="F", help="last f (default 0.95)")
    group.add_argument("--step", type=number("1e-6 <= step <= 0.2"), default=0.05, metavar="H",
                       help="largest arclength step (default 0.05)")
    group.add_argument("--max-steps", type=count(1), default=1000, metavar="N", help="at most N steps (default 1000)")
    group.add_argument("--nev", type=count(1), default=6, metavar="K",
                       help="eigenvalues computed nearest zero at every point (default 6)")
    group = parser.add_argument_group("phase-separated branches")
    group.add_argument("--no-switch", action="store_true",
                       help="stop after the homogeneous branch (default: switch at its first branch point)")
    group.add_argument("--switch-at", type=_indices, default=None, metavar="I,J,...|all",
                       help="switch at these branch points of the homogeneous branch, counted from 0 in the "
                            "order they are found, or at all (default: the first; on the disk the first "
                            "axisymmetric one)")
    group.add_argument("--switch-stop", type=number("0 < f < 1"), default=0.97, metavar="F",
                       help="the switched branches are followed in f up to F (default 0.97)")
    group.add_argument("--switch-low", type=number("0 < f < 1"), default=None, metavar="F",
                       help="and down to F (default --f-start): a subcritical branch leaves backwards and "
                            "turns at a fold that can lie far below its branch point")
    add_resume_argument(parser)
    add_model_options(parser)


def _indices(text: str):
    """--switch-at: 'all' or comma-separated branch point indices >= 0."""
    if text.strip() == "all":
        return "all"
    try:
        values = [int(part) for part in text.split(",")]
    except ValueError:
        values = [-1]
    if any(value < 0 for value in values):
        raise argparse.ArgumentTypeError(f"{text!r} is not 'all' or a list of branch point indices >= 0 (e.g. 0,2)")
    return sorted(set(values))


def _domain(args):
    from forms.spatial import Domain

    dim = args.dim
    shape = "interval" if dim == 1 else args.domain
    length = args.length if args.length is not None else (100.0 if dim == 1 else 20.0)
    if args.width is not None and shape != "rectangle":
        raise InputError("--width applies to --dim 2 --domain rectangle only")
    cells = args.cells if args.cells is not None else max(1, round(length * (4 if dim == 1 else 2)))
    return Domain(dim, shape, float(length), args.width, int(cells), args.degree)


def _run(args: argparse.Namespace) -> Report:
    from mpi4py import MPI

    from bifurcation import _compat
    from bifurcation.continuation import ContinuationSettings, continuation
    from bifurcation.eigen import StabilitySettings, StabilitySolver
    from forms.spatial import spatial_model

    params = model_from_args(args)
    for option, value in (("--f-start", args.f_start), ("--f-stop", args.f_stop)):
        if not 0 < value < 1:
            raise InputError(f"{option} {value!r} is outside the allowed range: 0 < f < 1")
    if args.f_start == args.f_stop:
        raise InputError("--f-start and --f-stop must differ")
    if args.switch_low is not None and args.switch_low >= args.switch_stop:
        raise InputError(f"--switch-low {args.switch_low!r} must lie below --switch-stop {args.switch_stop!r}")
    if not 1e-6 <= args.step <= 0.2:
        raise InputError(f"--step {args.step!r} is outside the allowed range: 1e-6 <= step <= 0.2")
    domain = _domain(args)
    comm = MPI.COMM_WORLD
    started = time.perf_counter()
    try:
        model = spatial_model(params, domain, args.f_start, comm=comm)
    except ParameterError as error:
        raise InputError(error.for_option(f"--{error.name}")) from None
    problem = model.problem
    log.info("%s, %d cells, P%d: %d unknowns on %d rank(s); homogeneous branch from f = %g to %g",
             _describe(domain), domain.cells, domain.degree, problem.size() + 1, comm.size, args.f_start, args.f_stop)
    resolution = _resolution(params, domain, args.f_start, args.f_stop)
    if resolution["cells_per_wavelength"] < 10:
        log.warning("the mesh is too coarse for the shortest unstable wavelength 2 pi/k_max = %.4g "
                    "(k_max = %.4g, at f = %.4g): %.1f cells per wavelength, at least 10 are needed; "
                    "raise --cells (or --degree)", 2 * math.pi / resolution["k_max"], resolution["k_max"],
                    resolution["f"], resolution["cells_per_wavelength"])
    solver = StabilitySolver(problem, StabilitySettings(nev=args.nev))
    out, checkpoint = for_command(args.out, args.resume, command_signature(args))
    args.out = out
    series = None
    if out is not None:
        from bifurcation.fields import FieldSeries

        series = FieldSeries(out / "homogeneous.xdmf", model.mesh, {"zeta": model.zeta_expression()})

    def on_point(system, point, state):
        if series is not None:
            series.write(float(point.index))
        stability = point.stability
        log.info("f = %.10f  p = %.8g  unstable %d  (%d Newton iterations)", point.parameters["f"],
                 point.functionals["p"], stability["n_unstable"], point.newton_iterations)

    settings = ContinuationSettings(step=min(args.step, 0.02), max_step=args.step, max_steps=args.max_steps,
                                    direction=1 if args.f_stop > args.f_start else -1)
    setup = time.perf_counter() - started
    branch = continuation(problem, "f", (args.f_start, args.f_stop), settings, stability=solver,
                          stream=None if out is None else out / STREAM, on_point=on_point, keep_event_states=True,
                          checkpoint=checkpoint)
    points = branch.points
    homogeneous = {"f": [p.parameters["f"] for p in points], "p": [p.functionals["p"] for p in points],
                   "n_unstable": [p.stability["n_unstable"] for p in points],
                   "count": [p.stability["count"] for p in points],
                   "eigenvalues": [p.stability["eigenvalues_re"] for p in points],
                   "newton_iterations": [p.newton_iterations for p in points]}
    bifurcations, modes = [], []
    neumann = domain.neumann_modes(max(8, 2 * len(branch.branch_points)))
    from forms.spatial import finite_size_spinodal, mode_wavenumber

    for index, bp in enumerate(branch.branch_points):
        ks = [mode_wavenumber(model, mode.u) for mode in bp.modes]
        entry = {"f": bp.value, "p": bp.record["functionals"]["p"], "gamma": bp.record["parameters"]["gamma"],
                 "kind": bp.kind, "k": ks[0], "k_modes": ks, "multiplicity": bp.multiplicity,
                 "parameter_error": bp.record["parameter_error"], "quadratic_coefficient": bp.quadratic_coefficient,
                 "n_unstable_before": bp.count_before, "n_unstable_after": bp.count_after,
                 "eigenvalues": [float(v.real) for v in bp.eigenvalues], "eps_min": bp.record["observables"]["eps_min"]}
        # the Neumann mode of the domain nearest the computed one, and where the dispersion
        # relation F k^2 + dPhi/dzeta = 0 puts its branch point (no mesh: the 0D closures)
        k_exact, multiplicity, label = min(neumann, key=lambda mode: abs(mode[0] - ks[0]))
        entry.update({"mode": label, "k_exact": k_exact, "multiplicity_exact": multiplicity})
        try:
            entry["f_analytic"] = finite_size_spinodal(params, k_exact)
        except InputError:
            entry["f_analytic"] = None
        bifurcations.append(entry)
        modes.append([model.gather_field(mode.u) for mode in bp.modes])
        if series is not None:
            from dolfinx import fem

            for j, mode in enumerate(bp.modes):
                function = fem.Function(problem.u.function_space)
                mode.u.copy(_compat.petsc_vector(function))
                _compat.scatter_forward(function)
                series.write_function(function, f"mode_{index}_{j}", 0.0)
    if series is not None:
        series.close()
    solver.destroy()
    switched_started = time.perf_counter()
    switched, profiles = _switched_branches(args, model, branch, bifurcations, out)
    switched_seconds = time.perf_counter() - switched_started
    for bp in branch.branch_points:
        bp.destroy()
    total = time.perf_counter() - started
    timing = {"setup_s": setup, **_split(branch.seconds)}
    timing["switched_branches_s"] = switched_seconds
    followed = [b["timing"] for b in _followed({"branches": switched})]
    timing["switched"] = {key: sum(t[key] for t in followed) for key in followed[0]} if followed else None
    timing["total_s"] = total
    data = {"homogeneous": homogeneous, "bifurcations": bifurcations, "branches": switched,
            "binodal": _binodal(params),
            "domain": {"dim": domain.dim, "shape": domain.shape, "length": domain.length,
                       "width": domain.rect_width if domain.shape == "rectangle" else None, "cells": domain.cells,
                       "degree": domain.degree, "unknowns": problem.size() + 1, "ranks": comm.size},
            "neumann_modes": [{"k": k, "multiplicity": mult, "mode": label} for k, mult, label in domain.neumann_modes(6)],
            "resolution": resolution, "stop_reason": branch.stop_reason, "counts": branch.counts, "timing": timing,
            "preset": args.preset, "params": params.as_dict(),
            "stream": None if out is None else str(out / STREAM)}
    summary = _summary(data, domain)
    figures = {"branches.png": lambda path: _plot_branch(data, path),
               "eigenvalues.png": lambda path: _plot_eigenvalues(data, path)}
    if modes:
        figures["modes.png"] = lambda path: _plot_modes(data, modes, path)
    if profiles:
        figures["profiles.png"] = lambda path: _plot_profiles(data, profiles, path)
    return Report(summary, data, figures)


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


def _switchable(domain, entry: dict) -> str | None:
    """Why switching at this branch point is refused, or None."""
    if domain.shape == "disk" and not entry["mode"].startswith("m = 0,"):
        return ("on the whole disk its branches are circles of rotated copies (a zero eigenvalue all along "
                "them); follow them on --domain half-disk")
    return None


def _switched_branches(args, model, branch, bifurcations, out) -> tuple[list[dict], list]:
    """Switch at the chosen branch points and follow every new branch; their records (interface
    keys per point) and, per branch, zeta profiles (1D) or snapshots (2D) for the plots."""
    points = branch.branch_points
    if args.no_switch or not points:
        return [], []
    if args.switch_at is None:
        chosen = [next((i for i, entry in enumerate(bifurcations[:len(points)])
                        if _switchable(model.domain, entry) is None), 0)]
        if bifurcations[chosen[0]]["n_unstable_before"] > 0 and chosen[0] == 0:
            # the homogeneous state was unstable from the start: the lower modes' branch points lie
            # below --f-start, and the one switched at is a higher mode's (several clusters)
            log.warning("the first branch point found (mode %s) has %d unstable mode(s) below it: --f-start %g lies "
                        "beyond the branch points of the lower modes; start lower to switch at the first mode",
                        bifurcations[0]["mode"], bifurcations[0]["n_unstable_before"], args.f_start)
    else:
        chosen = list(range(len(points))) if args.switch_at == "all" else args.switch_at
        missing = [i for i in chosen if i >= len(points)]
        if missing:
            log.warning("--switch-at %s: the homogeneous branch has %d branch point(s) (0 to %d); skipped",
                        ",".join(map(str, missing)), len(points), len(points) - 1)
            chosen = [i for i in chosen if i < len(points)]
    from forms.phase_separated import follow

    records, profiles = [], []
    for at in chosen:
        point, entry = points[at], bifurcations[at]
        refused = _switchable(model.domain, entry) or (
            "it was restored from a checkpoint without its state (run again without --resume to switch)"
            if point.state is None else None)
        if refused:
            log.warning("no switching at branch point %d (f = %.10f, mode %s): %s", at, point.value, entry["mode"], refused)
            records.append({"error": f"not switched: {refused}", "from_branch_point": at})
            continue
        low = min(min(args.f_start, args.f_stop) if args.switch_low is None else args.switch_low, point.value)
        high = max(args.switch_stop, point.value)
        log.info("switching at branch point %d, the %s at f = %.10f (mode %s), onto the phase-separated branches "
                 "(f from %g to %g)", at, point.kind, point.value, entry["mode"], low, high)
        stream = None if out is None else str(out / f"switched_{at}_{{mode}}_{{sign}}.jsonl")
        try:
            followed = follow(model, point, (low, high), keep_states=True, stream=stream)
        except ConvergenceError as error:
            # the homogeneous branch and its branch points stand; the failure is reported, not hidden
            log.warning("switching failed: %s", error)
            records.append({"error": str(error), "from_branch_point": at})
            continue
        for phase in followed:
            switched = phase.switched
            if not phase.rows:
                records.append({"error": switched.error, "from_branch_point": at, "direction": switched.mode,
                                "sign": switched.sign})
                phase.destroy()
                continue
            record = phase.as_record()
            for attempt in record["attempts"]:  # a failed attempt has no departure
                if not math.isfinite(attempt["departure"]):
                    attempt["departure"] = None
            rows = record.pop("points")
            record.update({key: [row[key] for row in rows] for key in ("f", "p", "eps_min", "f_gas", "n_unstable")})
            record["from_branch_point"] = at
            record["timing"] = _split(phase.branch.seconds)
            record["newton_iterations"] = sum(accepted.newton_iterations for accepted in phase.branch.points)
            index = len(profiles)  # one profile per followed branch so far
            records.append(record)
            if phase.switched.leaves < 0 and not phase.folds and min(record["f"]) <= low:
                log.warning("switched branch %d left its branch point backwards and reached f = %g without turning: "
                            "its fold lies lower (lower --switch-low)", index, low)
            for fold in phase.folds:
                bifurcations.append({"kind": "fold", "f": fold["f"], "p": fold["p"], "branch": index, "multiplicity": 1,
                                     "k": None})
            profiles.append(_profiles(model, phase, out, index))
            phase.destroy()
    return records, profiles


def _profiles(model, phase, out, index: int) -> list:
    """zeta - 1 along the branch: (f, x, zeta - 1) at up to 8 points (1D) or the last point (2D); with --out,
    every point's zeta in branch_<index>.xdmf."""
    from bifurcation import _compat

    problem = model.problem
    series = None
    if out is not None:
        from bifurcation.fields import FieldSeries

        series = FieldSeries(out / f"branch_{index}.xdmf", model.mesh, {"zeta": model.zeta_expression()})
    picks = set(np.linspace(0, len(phase.states) - 1, 8 if model.domain.dim == 1 else 4).round().astype(int).tolist())
    shown = []
    for i, state in enumerate(phase.states):
        if series is None and i not in picks:
            continue
        state.u.copy(_compat.petsc_vector(problem.u))
        _compat.scatter_forward(problem.u)
        if series is not None:
            series.write(float(i))
        if i in picks:
            x, u, _ = model.gather_field(state.u)
            shown.append((state.p, x, np.exp(u) if model.unknown == "log" else u - 1.0))  # zeta - 1, exact
    if series is not None:
        series.close()
    return shown


def _resolution(params, domain, f_start: float, f_stop: float) -> dict:
    """The shortest wavelength that turns unstable between f_start and f_stop, 2 pi/k_max with
    k_max^2 = max(-dPhi/dzeta / F) (the dispersion relation), and how many cells resolve it."""
    from forms.spatial import marginal_k2

    f = np.linspace(min(f_start, f_stop), max(f_start, f_stop), 200)
    k2 = marginal_k2(params, f)
    i = int(np.argmax(k2))
    k_max = math.sqrt(max(float(k2[i]), (math.pi / domain.length) ** 2))
    h = domain.length / domain.cells / domain.degree
    return {"k_max": k_max, "f": float(f[i]), "cells_per_wavelength": 2 * math.pi / (k_max * h)}


def _describe(domain) -> str:
    if domain.shape == "interval":
        return f"interval of length {domain.length:g}"
    if domain.shape == "rectangle":
        return f"rectangle {domain.length:g} x {domain.rect_width:g}"
    return f"{domain.shape} of diameter {domain.length:g}"


def _summary(data: dict, domain) -> str:
    h = data["homogeneous"]
    lines = [f"homogeneous branch on a {_describe(domain)} ({domain.cells} cells, P{domain.degree}, "
             f"{data['domain']['unknowns']} unknowns): {len(h['f'])} points from f = {h['f'][0]:.12g} to {h['f'][-1]:.12g} "
             f"({data['stop_reason']}), {data['timing']['total_s']:.2f} s"]
    if not data["bifurcations"]:
        lines.append("  no eigenvalue crosses zero: the homogeneous state keeps its stability")
    for b in data["bifurcations"]:
        if b["kind"] == "fold":
            lines.append(f"  fold of switched branch {b['branch']} at f = {b['f']:.12g}, p = {b['p']:.10g}")
            continue
        analytic = "" if b["f_analytic"] is None else f"; dispersion relation: {b['f_analytic']:.12g}"
        lines.append(f"  {b['kind']} at f = {b['f']:.12g} (+- {b['parameter_error']:.1e}{analytic}), p = {b['p']:.10g}, "
                     f"mode {b['mode']} (k = {b['k']:.6g}), multiplicity {b['multiplicity']}, "
                     f"unstable {b['n_unstable_before']} -> {b['n_unstable_after']}")
    for b in data["branches"]:
        if "f" not in b:
            lines.append(f"  branch point {b['from_branch_point']}: {b['error']}")
    for i, b in enumerate(_followed(data)):
        stopped = f"stopped: {b['error']}" if b.get("error") else b["stop_reason"]
        lines.append(f"  switched branch {i} (from branch point {b['from_branch_point']}, direction {b['direction']}, "
                     f"sign {b['sign']:+d}, "
                     f"leaves {b['leaves']}): {len(b['f'])} points, f from {min(b['f']):.6g} to {max(b['f']):.6g} ({stopped}), "
                     f"smallest zeta - 1 = {min(b['eps_min']):.3g}")
    if data.get("binodal") and data["branches"]:
        lines.append(f"  area rule at this Gamma: P* = {data['binodal']['P']:.10g}, f_gas = {data['binodal']['f_gas']:.10g}")
    return "\n".join(lines)


def _is_line(x: np.ndarray) -> bool:
    """Dof coordinates of a 1D mesh (one column, or a second one that is constant)."""
    return x.shape[1] == 1 or np.ptp(x[:, 1]) == 0


def _followed(data: dict) -> list[dict]:
    """The switched branches that have points (a failed switch is a record with its error only)."""
    return [b for b in data["branches"] if "f" in b]


def _stability_styled(axes, f, p, n_unstable, color: str, label: str) -> None:
    """One branch: stable stretches solid, unstable dashed, each drawn over the segments whose two
    ends share the property (the convention of bifurcation diagrams)."""
    f, p = np.asarray(f, dtype=float), np.asarray(p, dtype=float)
    unstable = np.array([count is None or count > 0 for count in n_unstable])
    for flag, style, which in ((False, "-", "stable"), (True, "--", "unstable")):
        keep = np.where(unstable[:-1] == flag, 1.0, np.nan)
        xs = np.column_stack([f[:-1], f[1:], np.full(len(f) - 1, np.nan)]).ravel()
        ys = np.column_stack([p[:-1] * keep, p[1:] * keep, np.full(len(f) - 1, np.nan)]).ravel()
        if np.isfinite(ys).any():
            axes.plot(xs, ys, color=color, ls=style, lw=1.4, label=f"{label}, {which}")


def _plot_branch(data: dict, path: Path) -> None:
    from matplotlib.figure import Figure

    figure = Figure(figsize=(6.8, 4.6), layout="constrained")
    axes = figure.subplots()
    h = data["homogeneous"]
    _stability_styled(axes, h["f"], h["p"], h["n_unstable"], "C0", "homogeneous")
    for i, b in enumerate(_followed(data)):
        _stability_styled(axes, b["f"], b["p"], b["n_unstable"], f"C{i + 1}",
                          f"branch {i} (from branch point {b['from_branch_point']}, sign {b['sign']:+d})")
    points = [b for b in data["bifurcations"] if b["kind"] != "fold"]
    folds = [b for b in data["bifurcations"] if b["kind"] == "fold"]
    if points:
        axes.plot([b["f"] for b in points], [b["p"] for b in points], "o", color="C3", ms=5, label="branch points")
    if folds:
        axes.plot([b["f"] for b in folds], [b["p"] for b in folds], "^", color="k", ms=6, label="folds")
    # where a switched branch's unstable count changes away from a fold: its own branch points
    secondary = [c for b in _followed(data) for c in b["stability_changes"] if c["kind"] != "fold"]
    if secondary:
        axes.plot([c["f"] for c in secondary], [c["p"] for c in secondary], "o", mfc="none", color="C3", ms=6,
                  label="branch points of switched branches")
    if data.get("binodal"):
        axes.axhline(data["binodal"]["P"], color="0.4", lw=0.8, ls=":", label=f"area rule P* = {data['binodal']['P']:.6g}")
    axes.set_xlabel(r"filling fraction $f$")
    axes.set_ylabel(r"pressure $p$")
    d = data["domain"]
    axes.set_title(f"{data['preset']}, $\\Gamma$ = {data['params']['gamma']:g}, {d['shape']} L = {d['length']:g}, "
                   f"{d['cells']} cells P{d['degree']}", fontsize=10)
    axes.legend(fontsize=7)
    figure.savefig(path, format="png", dpi=120)


def _plot_profiles(data: dict, profiles: list, path: Path) -> None:
    """1D: zeta - 1 against x along each branch, one panel per branch. 2D: snapshots of
    log10(zeta - 1), a row per branch (the half-disk drawn with its mirror image: the whole disk's
    symmetric state)."""
    from matplotlib.figure import Figure

    line = all(_is_line(x) for shown in profiles for _, x, _ in shown)
    columns = 1 if line else max(len(shown) for shown in profiles)
    figure = Figure(figsize=(6.8, 2.8 * len(profiles)) if line else (3.3 * columns, 2.9 * len(profiles)),
                    layout="constrained")
    grid = figure.subplots(len(profiles), columns, squeeze=False)
    mirrored = data["domain"]["shape"] == "half-disk"
    for row, (shown, branch) in enumerate(zip(profiles, _followed(data))):
        title = (f"branch {row} (from branch point {branch['from_branch_point']}, sign {branch['sign']:+d}); "
                 "cluster: small $\\zeta - 1$")
        if line:
            axes = grid[row, 0]
            for f, x, eps in shown:
                order = np.argsort(x[:, 0])
                axes.semilogy(x[order, 0], eps[order], lw=1, label=f"f = {f:.4f}")
            axes.set(xlabel="x", ylabel=r"$\zeta - 1$")
            axes.set_title(title, fontsize=9)
            axes.legend(fontsize=6, ncol=2)
            continue
        for column in range(columns):
            axes = grid[row, column]
            if column >= len(shown):
                axes.set_axis_off()
                continue
            f, x, eps = shown[column]
            X, Y, V = x[:, 0], x[:, 1], np.log10(eps)
            if mirrored:
                X, Y, V = np.concatenate([X, X]), np.concatenate([Y, -Y]), np.concatenate([V, V])
            image = axes.tripcolor(X, Y, V, shading="gouraud", cmap="viridis")
            figure.colorbar(image, ax=axes, label=r"$\log_{10}(\zeta - 1)$", shrink=0.8)
            axes.set_aspect("equal")
            axes.set_title(f"branch {row}, f = {f:.4f}", fontsize=8)
    figure.suptitle("phase-separated states along the switched branches", fontsize=10)
    figure.savefig(path, format="png", dpi=110)


def _plot_eigenvalues(data: dict, path: Path) -> None:
    from matplotlib.figure import Figure

    figure = Figure(figsize=(6.4, 4.4), layout="constrained")
    axes = figure.subplots()
    h = data["homogeneous"]
    for f, values in zip(h["f"], h["eigenvalues"]):
        axes.plot([f] * len(values), values, ".", color="C0", ms=3)
    axes.axhline(0.0, color="k", lw=0.6)
    for b in data["bifurcations"]:
        axes.axvline(b["f"], color="C3", lw=0.5, ls=":")
    axes.set_xlabel(r"filling fraction $f$")
    axes.set_ylabel(r"growth rate $\lambda$ (eigenvalues nearest 0)")
    axes.set_title("spectrum along the homogeneous branch (> 0: unstable)", fontsize=10)
    figure.savefig(path, format="png", dpi=120)


def _plot_modes(data: dict, modes: list, path: Path) -> None:
    from matplotlib.figure import Figure

    shown = modes[:6]
    columns = max(len(group) for group in shown)
    figure = Figure(figsize=(3.2 * columns + 0.4, 2.4 * len(shown)), layout="constrained")
    grid = figure.subplots(len(shown), columns, squeeze=False)
    for row, (group, b) in enumerate(zip(shown, data["bifurcations"])):
        for column in range(columns):
            axes = grid[row][column]
            if column >= len(group):
                axes.set_axis_off()
                continue
            x, values, cells = group[column]
            if _is_line(x):
                order = np.argsort(x[:, 0])
                axes.plot(x[order, 0], values[order], "C0-")
                axes.set_xlabel("x")
            else:
                axes.tripcolor(x[:, 0], x[:, 1], values, shading="gouraud", cmap="RdBu_r")
                axes.set_aspect("equal")
            axes.set_title(f"f = {b['f']:.6f}, k = {b['k_modes'][column]:.4g}", fontsize=8)
    figure.suptitle("critical modes at the branch points", fontsize=10)
    figure.savefig(path, format="png", dpi=110)


COMMANDS = [Command("branches", "spatial problem on a mesh: homogeneous branch, its spectrum and branch points",
                    _arguments, _run,
                    files=("branches.png", "eigenvalues.png", "modes.png", "profiles.png", f"{STREAM} (streamed point by point)",
                           "homogeneous.xdmf/.h5 (zeta and the critical modes, for ParaView)",
                           "branch_<i>.xdmf/.h5 (zeta along each switched branch)",
                           "switched_<branch point>_<direction>_<plus|minus>.jsonl (each switched branch, streamed)",
                           "checkpoint/"))]
