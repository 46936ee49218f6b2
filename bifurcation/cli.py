"""The `granular-bif` command line.

The engine owns the conventions every subcommand shares: `--json` prints exactly one JSON
object, `--out DIR` also writes it (and any figures) there, bad input exits with status 2
and one line on stderr, a solver that does not converge exits with status 3, and only MPI
rank 0 prints or writes. The subcommands themselves come from problem packages, which list
them under the entry-point group `bifurcation.commands`.
"""
from __future__ import annotations

import argparse
import logging
import sys
import time
import warnings
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path
from typing import Callable, Sequence

from bifurcation import io
from bifurcation.errors import ConvergenceError, InputError

__all__ = ["Command", "Report", "main", "number", "count", "PROGRAM"]

PROGRAM = "granular-bif"
ENTRY_POINT_GROUP = "bifurcation.commands"
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Report:
    """What a subcommand hands back: a human summary, the JSON data, figure writers by file name."""

    summary: str
    data: dict
    figures: dict[str, Callable[[Path], None]] = field(default_factory=dict)


@dataclass(frozen=True)
class Command:
    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], Report]


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise InputError(message)


def number(allowed: str) -> Callable[[str], float]:
    """argparse type: a finite float; the error message quotes the allowed range."""

    def convert(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = float("nan")
        if value != value or value in (float("inf"), float("-inf")):
            raise argparse.ArgumentTypeError(f"{text!r} is not a finite number (allowed: {allowed})")
        return value

    return convert


def count(minimum: int) -> Callable[[str], int]:
    """argparse type: an integer >= minimum; the error message quotes the range."""

    def convert(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer (allowed: >= {minimum})") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{value} is outside the allowed range: >= {minimum}")
        return value

    return convert


def load_commands() -> list[Command]:
    commands = []
    for entry in entry_points(group=ENTRY_POINT_GROUP):
        commands.extend(entry.load())
    return sorted(commands, key=lambda command: command.name)


def petsc_options(tokens: Sequence[str]) -> dict[str, str]:
    """PETSc options (`-name [value]`, one dash, as in `-bif_corrector_ksp_type gmres`) from the
    arguments argparse did not know; anything else there, such as a misspelt `--option`, is an error."""
    options, key = {}, None
    for token in tokens:
        is_key = token.startswith("-") and len(token) > 1 and (token[1].isalpha() or token[1] == "_")
        if is_key:
            key = token[1:]
            options[key] = ""
        elif key is not None and options[key] == "":
            options[key] = token
        else:
            raise InputError(f"unrecognized argument: {token}")
    return options


def build_parser(commands: Sequence[Command]) -> argparse.ArgumentParser:
    parser = _Parser(prog=PROGRAM, description="Continuation and bifurcation of vibrated granular monolayers.",
                     epilog="Arguments with one dash, such as -bif_corrector_ksp_type gmres, go to PETSc's options database.")
    subparsers = parser.add_subparsers(title="subcommands", dest="command", required=True, metavar="SUBCOMMAND")
    for command in commands:
        sub = subparsers.add_parser(command.name, help=command.help, description=command.help)
        sub.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
        sub.add_argument("--out", type=Path, metavar="DIR", help="also write the JSON and plots to DIR")
        sub.add_argument("--quiet", action="store_true", help="no progress messages on stderr")
        command.add_arguments(sub)
        sub.set_defaults(run=command.run)
    return parser


def _emit(args: argparse.Namespace, report: Report) -> None:
    if args.out is not None:
        written = [io.write_json(args.out / f"{args.command}.json", report.data)]
        for name, write in report.figures.items():
            written.append(io.write_atomic(args.out / name, write))
        log.info("wrote %s", ", ".join(str(path) for path in written))
    if args.json:
        print(io.dumps(report.data))
    else:
        print(report.summary)


def main(argv: Sequence[str] | None = None) -> int:
    """Run one subcommand; returns the exit status (0, 2 for bad input, 3 for no convergence)."""
    root = io.is_root()
    try:
        parser = build_parser(load_commands())
        args, unknown = parser.parse_known_args(argv)
        options = petsc_options(unknown)
        if options:  # PETSc is imported only when asked for
            from petsc4py import PETSc

            for key, value in options.items():
                PETSc.Options().setValue(key, value)
        logging.basicConfig(
            stream=sys.stderr,
            format=f"{PROGRAM}: %(message)s",
            level=logging.WARNING if (args.quiet or not root) else logging.INFO,
        )
        started = time.perf_counter()
        # Trial points of the solvers may overflow on the way; results are checked for finiteness
        # and residuals instead, and the user sees one line, not numpy's warnings.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            report = args.run(args)
        report.data.setdefault("timing", {})["total_s"] = time.perf_counter() - started
        if root:
            _emit(args, report)
    except (InputError, ConvergenceError) as error:
        if root:
            print(f"{PROGRAM}: error: {error}", file=sys.stderr)
        return error.exit_status
    except OSError as error:  # --out not writable: nothing is lost but this run's files
        if root:
            print(f"{PROGRAM}: error: --out {args.out}: cannot write there ({error.strerror or error})", file=sys.stderr)
        return InputError.exit_status
    return 0
