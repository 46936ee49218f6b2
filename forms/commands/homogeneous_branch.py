"""The `homogeneous-branch` subcommand: the homogeneous granular branch continued by the engine."""
from __future__ import annotations

import argparse
import logging


from bifurcation.checkpoint import add_resume_argument, command_signature, for_command
from bifurcation.cli import Command, Report, count, number
from bifurcation.errors import InputError
from forms.commands.granular import add_model_options, model_from_args
from forms.plots.homogeneous_branch import figure
from forms.parameters import ALLOWED_RANGES, ParameterError

__all__ = ["COMMANDS"]

log = logging.getLogger(__name__)
STREAM = "homogeneous-branch.jsonl"


def _arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--param", choices=("f", "gamma"), default="f",
                        help="continuation parameter: filling fraction f (at fixed --gamma) or Gamma (at fixed --f)")
    parser.add_argument("--start", type=number("0 < f < 1, or gamma > gamma1"), metavar="X",
                        help="first value of the parameter (default 0.05 for f, gamma1 + 0.05 for gamma)")
    parser.add_argument("--stop", type=number("0 < f < 1, or gamma > gamma1"), metavar="X",
                        help="last value of the parameter (default 0.99 for f, 3 for gamma)")
    parser.add_argument("--f", type=number(ALLOWED_RANGES["f"]), default=0.5, metavar="F",
                        help=f"fixed filling fraction with --param gamma, {ALLOWED_RANGES['f']} (default 0.5)")
    parser.add_argument("--step", type=number("1e-7 <= step <= 0.5"), default=0.02, metavar="H",
                        help="initial arclength step, 1e-7 <= H <= 0.5 (default 0.02)")
    parser.add_argument("--max-steps", type=count(1), default=500, metavar="N",
                        help="at most N continuation steps after the first point (default 500)")
    add_resume_argument(parser)
    add_model_options(parser)


def _check(name: str, value: float, params) -> None:
    if name == "f" and not 0 < value < 1:
        raise InputError(f"--start/--stop {value!r} is outside the allowed range: 0 < f < 1")
    if name == "gamma" and not value > params.gamma1:
        raise InputError(f"--start/--stop {value!r} is outside the allowed range: gamma > gamma1 = {params.gamma1!r}")


def _run(args: argparse.Namespace) -> Report:
    # dolfinx and PETSc load here, not when the command line is built: the 0D commands never need them.
    from bifurcation.continuation import ContinuationSettings, continuation
    from forms.homogeneous_branch import homogeneous_problem, spinodal_test

    params = model_from_args(args)
    name = args.param
    start = args.start if args.start is not None else (0.05 if name == "f" else params.gamma1 + 0.05)
    stop = args.stop if args.stop is not None else (0.99 if name == "f" else 3.0)
    for value in (start, stop):
        _check(name, value, params)
    if start == stop:
        raise InputError("--start and --stop must differ")
    if not 1e-7 <= args.step <= 0.5:
        raise InputError(f"--step {args.step!r} is outside the allowed range: 1e-7 <= step <= 0.5")
    f, gamma = (start, params.gamma) if name == "f" else (args.f, start)
    try:
        problem = homogeneous_problem(params, f, gamma)
    except ParameterError as error:
        raise InputError(error.for_option(f"--{error.name}")) from None
    settings = ContinuationSettings(step=args.step, max_step=max(args.step, 0.2), max_steps=args.max_steps,
                                    direction=1 if stop > start else -1)
    out, checkpoint = for_command(args.out, args.resume, command_signature(args))
    args.out = out
    stream = None if out is None else out / STREAM
    log.info("homogeneous branch in %s from %g to %g%s", name, start, stop, f" (streaming to {stream})" if stream else "")
    branch = continuation(problem, name, (start, stop), settings, events=[spinodal_test(name)], stream=stream,
                          checkpoint=checkpoint)
    points = [{"f": point.parameters["f"], "gamma": point.parameters["gamma"], "p": point.functionals["p"],
               "T_h": point.functionals["T_h"], "E_v": point.functionals["E_v"],
               "newton_iterations": point.newton_iterations, "step": point.step} for point in branch.points]
    special = [{"kind": event.kind, "f": event.record["parameters"]["f"], "gamma": event.record["parameters"]["gamma"],
                "p": event.record["functionals"]["p"]} for event in branch.events]
    data = {"param": name, "start": start, "stop": stop, "reached": points[-1][name], "points": points, "special": special,
            "stop_reason": branch.stop_reason, "preset": args.preset, "params": params.as_dict(),
            "stream": None if stream is None else str(stream)}
    fixed = f"Gamma = {params.gamma!r}" if name == "f" else f"f = {args.f!r}"
    reached = points[-1][name]
    lines = [f"homogeneous branch in {name} from {start!r} to {stop!r} at {fixed}: {len(points)} points ({branch.stop_reason})"]
    if branch.stop_reason != "parameter bound":
        lines.append(f"  stopped at {name} = {reached:.12g} before reaching --stop {stop!r}; raise --max-steps or --step to go on")
    lines += [f"  {s['kind']}: f = {s['f']:.12g}, Gamma = {s['gamma']:.12g}, p = {s['p']:.12g}" for s in special]
    if not special:
        lines.append(f"  no spinodal between {name} = {start!r} and {reached:.12g}")
    return Report("\n".join(lines), data,
                  {"homogeneous-branch.png": lambda path: figure(data).savefig(path, format="png", dpi=120)})


COMMANDS = [Command("homogeneous-branch", "homogeneous branch continued in f or Gamma, spinodal located",
                    _arguments, _run, files=("homogeneous-branch.png", f"{STREAM} (streamed point by point)"),
                    # The engine solves systems of at most newton.DENSE_LIMIT unknowns on one rank
                    # with LAPACK, and this problem lives on one cell on COMM_SELF (every rank solves it).
                    no_petsc="its one-cell problem is solved densely with LAPACK, not by a PETSc KSP")]
