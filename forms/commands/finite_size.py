"""The `finite-size-diagram` subcommand: the finite-size spinodal and binodal of the interval (or of
a 2D domain: the rectangle's stripe, the half-disk's cluster at the wall) in (Gamma, f), by
two-parameter continuation on the mesh. Options and output only: the run is
`forms.finite_size.finite_size_diagram`."""
from __future__ import annotations

import argparse

from bifurcation.cli import Command, Report, count, number
from bifurcation.errors import InputError
from forms.branches import describe
from forms.commands.branches import add_domain_arguments, domain_from_args
from forms.commands.granular import add_model_options, model_from_args

__all__ = ["COMMANDS"]

# the 2D domains whose first Neumann mode is simple (the whole disk's is double)
SHAPES = ("rectangle", "half-disk", "quarter-disk")


def _arguments(parser: argparse.ArgumentParser) -> None:
    add_domain_arguments(parser, SHAPES, degree=2)
    group = parser.add_argument_group("the Gamma range")
    group.add_argument("--gamma-min", type=number("gamma1 < gamma-min < gamma-max"), default=0.7, metavar="G",
                       help="smallest Gamma (default 0.7)")
    group.add_argument("--gamma-max", type=number("gamma-min < gamma-max"), default=1.1, metavar="G",
                       help="largest Gamma (default 1.1)")
    group.add_argument("--points", type=count(3), default=21, metavar="N",
                       help="Gamma values sampled on each curve, both ends included (default 21)")
    group = parser.add_argument_group("the resolution check")
    group.add_argument("--no-resolution-check", dest="resolution_check", action="store_false",
                       help="skip the second run on half the cells (by default both curves are recomputed there "
                            "and each grid value whose f moves by more than --resolution-tol is listed as unresolved)")
    group.add_argument("--resolution-tol", type=number("resolution-tol > 0"), default=1e-3, metavar="DF",
                       help="the largest change of f on half the cells of a resolved value (default 1e-3)")
    add_model_options(parser)


def _run(args: argparse.Namespace) -> Report:
    from forms.finite_size import FiniteSizeSettings, finite_size_diagram

    params = model_from_args(args)
    if not args.gamma_min > params.gamma1:
        raise InputError(f"--gamma-min {args.gamma_min!r} is outside the allowed range: gamma-min > gamma1 = {params.gamma1!r}")
    if not args.gamma_max > args.gamma_min:
        raise InputError(f"--gamma-max {args.gamma_max!r} is outside the allowed range: gamma-max > gamma-min = "
                         f"{args.gamma_min!r}")
    domain = domain_from_args(args)
    settings = FiniteSizeSettings(gamma_min=args.gamma_min, gamma_max=args.gamma_max, points=args.points,
                                  resolution_check=args.resolution_check, resolution_tolerance=args.resolution_tol)
    diagram = finite_size_diagram(params, domain, settings)
    data = {**diagram.as_json(), "preset": args.preset, "params": params.as_dict()}
    from forms.plots.finite_size import figure

    return Report(_summary(diagram), data, {"finite-size-diagram.png": lambda path: figure(data).savefig(path, format="png", dpi=120)})


def _summary(diagram) -> str:
    d = diagram.domain
    lines = [f"finite-size diagram on the {describe(d)} ({d.cells} cells, P{d.degree}), "
             f"Gamma from {diagram.gamma[0]:g} to {diagram.gamma[-1]:g}: {diagram.timing['total_s']:.2f} s"]
    lines.append("   Gamma        spinodal f (box)   bulk            binodal f (box)    bulk")
    s, b, bulk = diagram.spinodal, diagram.binodal, diagram.bulk
    for i, gamma in enumerate(bulk["gamma"]):
        box_s = s["f"][i] if s else float("nan")
        box_b = b["f"][i] if b else float("nan")
        lines.append(f"  {gamma:.10g}  {box_s:.12g}  {bulk['spinodal'][i]:.10g}  {box_b:.12g}  {bulk['binodal'][i]:.10g}")
    for point in diagram.codim2:
        where = (f"Gamma = {point['gamma']:.10g}" if point["located"] else
                 f"Gamma between {point['between'][0]:.10g} and {point['between'][1]:.10g} (not located: {point['reason']})")
        lines.append(f"  {point['kind']} on the {point['curve']} curve at {where}, f = {point['f']:.10g}")
    if not diagram.codim2:
        lines.append("  no codimension-2 point in the range")
    for stop in diagram.stops:
        lines.append(f"  the {stop['curve']} curve ({'up' if stop['direction'] > 0 else 'down'}) ended at Gamma = "
                     f"{stop['gamma']:.10g}: {stop['reason']}")
    check = diagram.resolution
    if check.get("failed"):
        lines.append(f"  resolution check on {check['cells']} cells failed ({check['failed']}): every value is unchecked")
    elif check:
        unresolved = check["unresolved"]
        lines.append(f"  resolution check on {check['cells']} cells: "
                     + (f"{len(unresolved)} value(s) move by more than {check['tolerance']:g} or are reached on one "
                        f"mesh only (rerun with --cells {2 * d.cells}): "
                        + ", ".join(f"{u['curve']} at Gamma = {u['gamma']:.6g}" for u in unresolved)
                        if unresolved else f"every value moves by at most {check['tolerance']:g}"))
    return "\n".join(lines)


COMMANDS = [Command("finite-size-diagram", "finite-size spinodal and binodal of a box in (Gamma, f), from the PDE",
                    _arguments, _run, files=("finite-size-diagram.png",))]
