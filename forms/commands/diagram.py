"""The `diagram` subcommand: the 1D box's bifurcation diagram in f, the homogeneous branch and its
n-front branches with their stability on the whole box. Options and output only: the run is
`forms.diagram.diagram`."""
from __future__ import annotations

import argparse

from bifurcation.checkpoint import Records, add_resume_argument, command_signature, for_command
from bifurcation.cli import Command, Report, count, number
from forms.commands.granular import add_model_options, model_from_args
from forms.diagram import DiagramSettings, default_cells

__all__ = ["COMMANDS"]

DEFAULTS = DiagramSettings()


def _arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("box and discretisation")
    group.add_argument("--length", type=number("0 < L <= 1e7"), default=100.0, metavar="L",
                       help="the interval's length in particle diameters (default 100)")
    group.add_argument("--cells", type=count(1), metavar="N",
                       help="cells along the length, a multiple of 1, 2, .., --fronts (default: the first such "
                            "number at or above 4 per diameter)")
    group.add_argument("--degree", type=int, choices=(1, 2), default=1, help="Lagrange degree (default 1)")
    group = parser.add_argument_group("diagram")
    group.add_argument("--depth", type=count(0), default=DEFAULTS.depth, metavar="D",
                       help=f"0: the homogeneous branch; 1: and its n-front branches; 2: and their own branch "
                            f"points on the box, bracketed (0 to 2, default {DEFAULTS.depth})")
    group.add_argument("--fronts", type=count(1), default=DEFAULTS.fronts, metavar="N",
                       help=f"the n-front branches for n = 1 .. N (default {DEFAULTS.fronts})")
    group.add_argument("--f-start", type=number("0 < f < 1"), default=DEFAULTS.f_start, metavar="F",
                       help=f"the homogeneous branch starts here, below its first branch point (default {DEFAULTS.f_start:g})")
    group.add_argument("--f-stop", type=number("0 < f < 1"), default=DEFAULTS.f_stop, metavar="F",
                       help=f"the n-front branches are followed up to F (default {DEFAULTS.f_stop:g})")
    group.add_argument("--f-low", type=number("0 < f < 1"), default=DEFAULTS.f_low, metavar="F",
                       help=f"and down to F, below their folds (default {DEFAULTS.f_low:g})")
    group.add_argument("--max-points", type=count(2), default=DEFAULTS.max_points, metavar="N",
                       help=f"points per branch at most (default {DEFAULTS.max_points})")
    add_resume_argument(parser)
    add_model_options(parser)


def _run(args: argparse.Namespace) -> Report:
    from forms.diagram import diagram
    from forms.spatial import Domain

    params = model_from_args(args)
    settings = DiagramSettings(depth=args.depth, fronts=args.fronts, f_start=args.f_start, f_stop=args.f_stop,
                               f_low=args.f_low, max_points=args.max_points)
    cells = args.cells if args.cells is not None else default_cells(args.length, args.fronts)
    domain = Domain(1, "interval", float(args.length), None, int(cells), args.degree)
    signature = command_signature(args)
    out, checkpoint = for_command(args.out, args.resume, signature)
    args.out = out
    records = None if checkpoint is None else Records(checkpoint, resume=args.resume is not None)
    result = diagram(params, domain, settings, out=out, records=records)
    data = {**result.as_record(), "preset": args.preset}
    from forms.plots.diagram import figures

    return Report(_summary(data), data, figures(data))


def _fronts(n: int) -> str:
    return f"{n} front{'s' * (n > 1)}"


def _summary(data: dict) -> str:
    d = data["domain"]
    lines = [f"diagram of the interval of length {d['length']:g} ({d['cells']} cells, P{d['degree']}) at Gamma = "
             f"{data['gamma']:g}: {len(data['branches'])} branches, {data['timing']['total_s']:.1f} s"]
    for b in data["branches"]:
        if b["mirror_of"] is not None:
            lines.append(f"  branch {b['id']}: {_fronts(b['fronts'])}, sign {b['sign']:+d}: mirror image ({b['symmetry']}) "
                         f"of branch {b['mirror_of']}")
            continue
        p = b["points"]
        what = "homogeneous" if b["kind"] == "homogeneous" else f"{_fronts(b['fronts'])}, sign {b['sign']:+d}"
        folds = ", ".join(f"{fold['f']:.6g}" for fold in b["folds"]) or "none"
        lines.append(f"  branch {b['id']} ({what}): {len(p['f'])} points, f from {min(p['f']):.6g} to {max(p['f']):.6g} "
                     f"({b['error'] or b['stop_reason']}), folds at f = {folds}, unstable counts "
                     f"{sorted(set(p['n_unstable']))}, {sum(p['marginal'])} marginal points, floors up to "
                     f"{max(p['floor']):.2g}")
        for bp in b["branch_points"]:
            if "mode" in bp:
                lines.append(f"    branch point at f = {bp['f']:.10g} (mode {bp['mode']}, dispersion relation "
                             f"{bp['f_analytic']:.10g}), unstable {bp['n_unstable_before']} -> {bp['n_unstable_after']}: "
                             f"{bp['action']}")
            elif bp["kind"] == "branch_point":
                lines.append(f"    branch point between f = {bp['between'][0]:.8g} and {bp['between'][1]:.8g}, unstable "
                             f"{bp['n_unstable_before']} -> {bp['n_unstable_after']}: {bp['action']}")
    return "\n".join(lines)


COMMANDS = [Command("diagram", "the 1D box's bifurcation diagram in f: homogeneous and n-front branches, their stability",
                    _arguments, _run,
                    files=("diagram.png", "branch-<id>.jsonl (each branch, streamed point by point)",
                           "branch-<id>.xdmf/.h5 (zeta and f along each branch, for ParaView; time: f on the "
                           "homogeneous branch, the point's index on the others)", "checkpoint/"))]
