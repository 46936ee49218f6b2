"""The `branches` subcommand: the spatial problem on a mesh, its homogeneous branch continued in f
(or in Gamma at fixed f, `--param gamma`),
the spectrum along it, its branch points (the finite-size spinodal and the modes after it) and the
switched branches. Options and output only: the run is `forms.branches.branches`."""
from __future__ import annotations

import argparse

from bifurcation.checkpoint import add_resume_argument, command_signature, for_command
from bifurcation.cli import Command, Report, count, number
from bifurcation.errors import InputError
from forms.branches import PARAMETERS, SOLVERS, STREAM, SYMBOLS, BranchesSettings, branches, describe, to_json
from forms.commands.granular import add_model_options, model_from_args

__all__ = ["COMMANDS", "add_domain_arguments", "domain_from_args"]

DEFAULTS = BranchesSettings()


def add_domain_arguments(parser: argparse.ArgumentParser, shapes=("rectangle", "disk", "half-disk", "quarter-disk"),
                         degree: int = 1) -> None:
    """--dim, --domain (one of `shapes`), --length, --width, --cells and --degree (default `degree`),
    read back by `domain_from_args`."""
    group = parser.add_argument_group("domain and discretisation")
    group.add_argument("--dim", type=int, choices=(1, 2), default=1,
                       help="1: an interval; 2: the domain of --domain (default 1)")
    group.add_argument("--domain", choices=shapes, default="rectangle",
                       help="the 2D domain (default rectangle; ignored in 1D). half-disk: the disk's states "
                            "symmetric about a diameter, where a cluster at the wall is one state rather than a "
                            "circle of rotated copies")
    group.add_argument("--length", type=number("0 < L <= 1e7"), metavar="L",
                       help="interval length, rectangle side or disk diameter, in particle diameters (default 100 in 1D, 20 in 2D)")
    group.add_argument("--width", type=number("0 < W <= 1e7"), metavar="W",
                       help="the rectangle's other side (default 0.6 L, so that its first modes are simple)")
    group.add_argument("--cells", type=count(1), metavar="N",
                       help="cells along the length (the disk: cell size L/N; default 4 per diameter in 1D, 2 in 2D)")
    group.add_argument("--degree", type=int, choices=(1, 2), default=degree, help=f"Lagrange degree (default {degree})")


def _arguments(parser: argparse.ArgumentParser) -> None:
    add_domain_arguments(parser)
    group = parser.add_argument_group("continuation")
    group.add_argument("--param", choices=PARAMETERS, default=DEFAULTS.param,
                       help="continuation parameter: the filling fraction f (at --gamma) or Gamma (at --f) "
                            f"(default {DEFAULTS.param})")
    group.add_argument("--f-start", type=number("0 < f < 1"), default=DEFAULTS.f_start, metavar="F",
                       help=f"first f (default {DEFAULTS.f_start:g})")
    group.add_argument("--f-stop", type=number("0 < f < 1"), default=DEFAULTS.f_stop, metavar="F",
                       help=f"last f (default {DEFAULTS.f_stop:g})")
    group.add_argument("--f", type=number("0 < f < 1"), default=DEFAULTS.f, metavar="F",
                       help=f"the fixed filling fraction with --param gamma (default {DEFAULTS.f:g})")
    group.add_argument("--gamma-start", type=number("gamma1 < gamma <= 1e50"), default=DEFAULTS.gamma_start, metavar="G",
                       help=f"first Gamma with --param gamma (default {DEFAULTS.gamma_start:g})")
    group.add_argument("--gamma-stop", type=number("gamma1 < gamma <= 1e50"), default=DEFAULTS.gamma_stop, metavar="G",
                       help=f"last Gamma with --param gamma (default {DEFAULTS.gamma_stop:g})")
    group.add_argument("--step", type=number("1e-6 <= step <= 0.2"), default=DEFAULTS.step, metavar="H",
                       help=f"largest arclength step (default {DEFAULTS.step:g})")
    group.add_argument("--max-steps", type=count(1), default=DEFAULTS.max_steps, metavar="N",
                       help=f"at most N steps (default {DEFAULTS.max_steps})")
    group.add_argument("--nev", type=count(1), default=DEFAULTS.nev, metavar="K",
                       help=f"eigenvalues computed nearest zero at every point (default {DEFAULTS.nev})")
    group.add_argument("--solver", choices=SOLVERS, default=DEFAULTS.solver,
                       help="the corrector's linear solves: direct (MUMPS on the whole bordered matrix), iterative "
                            "(GMRES + hypre BoomerAMG with deflated block elimination), auto: direct while it "
                            f"fits in memory (default {DEFAULTS.solver})")
    group = parser.add_argument_group("phase-separated branches")
    group.add_argument("--no-switch", action="store_true",
                       help="stop after the homogeneous branch (default: switch at its first branch point)")
    group.add_argument("--switch-at", type=_indices, default=None, metavar="I,J,...|all",
                       help="switch at these branch points of the homogeneous branch, counted from 0 in the "
                            "order they are found, or at all (default: the first; on the disk the first "
                            "axisymmetric one)")
    group.add_argument("--switch-stop", type=number("0 < f < 1, or gamma > gamma1"), default=None, metavar="X",
                       help="the switched branches are followed in the continuation parameter up to X (default "
                            "f = 0.97; with --param gamma the larger of --gamma-start and --gamma-stop)")
    group.add_argument("--switch-low", type=number("0 < f < 1, or gamma > gamma1"), default=None, metavar="X",
                       help="and down to X (default the lower end of the homogeneous branch's range): a subcritical "
                            "branch leaves towards the stable side (lower f, higher Gamma) and turns at a fold "
                            "that can lie far from its branch point")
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


def domain_from_args(args):
    """The `forms.spatial.Domain` of the options of `add_domain_arguments`."""
    from forms.spatial import Domain

    dim = args.dim
    shape = "interval" if dim == 1 else args.domain
    length = args.length if args.length is not None else (100.0 if dim == 1 else 20.0)
    if args.width is not None and shape != "rectangle":
        raise InputError("--width applies to --dim 2 --domain rectangle only")
    cells = args.cells if args.cells is not None else max(1, round(length * (4 if dim == 1 else 2)))
    return Domain(dim, shape, float(length), args.width, int(cells), args.degree)


def _settings(args: argparse.Namespace) -> BranchesSettings:
    return BranchesSettings(f_start=args.f_start, f_stop=args.f_stop, step=args.step, max_steps=args.max_steps,
                            nev=args.nev, switch=not args.no_switch,
                            switch_at=None if args.switch_at is None else
                            ("all" if args.switch_at == "all" else tuple(args.switch_at)),
                            switch_stop=args.switch_stop, switch_low=args.switch_low, solver=args.solver,
                            param=args.param, f=args.f, gamma_start=args.gamma_start, gamma_stop=args.gamma_stop)


def _run(args: argparse.Namespace) -> Report:
    params = model_from_args(args)
    settings = _settings(args)
    domain = domain_from_args(args)
    out, checkpoint = for_command(args.out, args.resume, command_signature(args))
    args.out = out
    result = branches(params, domain, settings, out=out, checkpoint=checkpoint)
    from forms.plots.branches import figures

    return Report(_summary(result), to_json(result, args.preset), figures(result, args.preset))


def _summary(result) -> str:
    h, domain = result.homogeneous, result.domain
    name = result.settings.param
    symbol = SYMBOLS[name]
    along = lambda point: getattr(point, name)
    fixed = "" if name == "f" else f" at f = {result.settings.f:.12g}"
    lines = [f"homogeneous branch on the {describe(domain)} ({domain.cells} cells, P{domain.degree}, "
             f"{result.unknowns} unknowns){fixed}: {len(h)} points from {symbol} = {along(h[0]):.12g} to "
             f"{along(h[-1]):.12g} ({result.stop_reason}), {result.timing['total_s']:.2f} s"]
    if not result.branch_points:
        lines.append("  no eigenvalue crosses zero: the homogeneous state keeps its stability")
    for b in result.branch_points:
        if name == "f":
            analytic = "" if b.f_analytic is None else f"; dispersion relation: {b.f_analytic:.12g}"
        else:
            analytic = "" if b.gamma_analytic is None else f"; dispersion relation: {b.gamma_analytic:.12g}"
        error = "?" if b.parameter_error is None else f"{b.parameter_error:.1e}"
        lines.append(f"  {b.kind} at {symbol} = {along(b):.12g} (+- {error}{analytic}), p = {b.p:.10g}, "
                     f"mode {b.mode} (k = {b.k:.6g}), multiplicity {b.multiplicity}, "
                     f"unstable {b.n_unstable_before} -> {b.n_unstable_after}")
    for fold in result.folds:
        lines.append(f"  fold of switched branch {fold.branch} at {symbol} = {along(fold):.12g}, p = {fold.p:.10g}")
    for b in result.switched:
        if not b.followed:
            lines.append(f"  branch point {b.record['from_branch_point']}: {b.record['error']}")
    for i, b in enumerate(r.record for r in result.followed):
        stopped = f"stopped: {b['error']}" if b.get("error") else b["stop_reason"]
        lines.append(f"  switched branch {i} (from branch point {b['from_branch_point']}, direction {b['direction']}, "
                     f"sign {b['sign']:+d}, "
                     f"leaves {b['leaves']}): {len(b['f'])} points, {symbol} from {min(b[name]):.6g} to "
                     f"{max(b[name]):.6g} ({stopped}), smallest zeta - 1 = {min(b['eps_min']):.3g}")
    if result.binodal and result.switched:
        where = "this Gamma" if name == "f" else f"Gamma = {result.binodal['gamma']:.10g} (its gas at this f)"
        lines.append(f"  area rule at {where}: P* = {result.binodal['P']:.10g}, f_gas = {result.binodal['f_gas']:.10g}")
    followed = [r.record for r in result.followed]
    stalled = sum(p.newton_reason != "converged" for p in h) + sum(
        reason != "converged" for b in followed for reason in b["newton_reason"])
    marginal = sum(bool(p.stability.get("marginal")) for p in h) + sum(bool(m) for b in followed for m in b["marginal"])
    total = len(h) + sum(len(b["f"]) for b in followed)
    lines.append(f"  of {total} points: {stalled} accepted by Newton at a stall (round-off floor), {marginal} marginal "
                 "(an eigenvalue within the eigen-solve's resolution floor: neither stable nor unstable)")
    return "\n".join(lines)


COMMANDS = [Command("branches", "spatial problem on a mesh: homogeneous branch, its spectrum and branch points",
                    _arguments, _run,
                    files=("branches.png", "eigenvalues.png", "modes.png", "profiles.png", f"{STREAM} (streamed point by point)",
                           "homogeneous.xdmf/.h5 (zeta, the parameter f or gamma and the critical modes, for "
                           "ParaView; time: the parameter where it increases, else the arclength)",
                           "branch_<i>.xdmf/.h5 (zeta and the parameter along each switched branch; time: the "
                           "parameter, or the arclength where it turns)",
                           "switched_<branch point>_<direction>_<plus|minus>.jsonl (each switched branch, streamed)",
                           "checkpoint/"))]
