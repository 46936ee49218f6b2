"""The `granular-bif` command line.

The engine owns the conventions every subcommand shares: `--json` prints exactly one JSON
object, `--out DIR` also writes it (and the command's other files) there, bad input exits with
status 2 and one line on stderr, a solver that does not converge exits with status 3, a fault
of the machine (a file, the JIT cache) exits with status 1 and one line, and only MPI rank 0
prints or writes. Only progress, warnings and errors reach stderr. The subcommands themselves
come from problem packages, which list them under the entry-point group
`bifurcation.commands`. In a source tree (a checkout, or the editable install that `make`
makes) the list is read from the tree's pyproject.toml, which is what an installation copies:
it works without installing, a command added there needs no reinstall, and the 15 ms of
importing importlib.metadata are saved on every call.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

from bifurcation import io, jit
from bifurcation.errors import ConvergenceError, EnvironmentFault, InputError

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
    """A subcommand. files: what --out writes besides NAME.json (the figures of its Report, and
    anything the command streams); no_petsc: why PETSc options would have no effect on it
    (empty: its solvers read PETSc's options database)."""

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], Report]
    files: tuple[str, ...] = ()
    no_petsc: str = ""


class _Parser(argparse.ArgumentParser):
    """Errors as InputError; no abbreviated options, so that an option a command does not take
    (phase-diagram's --gamma) is an error rather than a prefix of another one (--gamma1)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, allow_abbrev=False, **kwargs)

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
    targets = _source_tree_targets()
    if not targets:
        from importlib.metadata import entry_points

        targets = [entry.value for entry in entry_points(group=ENTRY_POINT_GROUP)]
    if not targets:
        raise EnvironmentFault(f"no subcommands found: install the program first (`make .venv/.installed` in its "
                               f"checkout), then run .venv/bin/{PROGRAM}")
    commands = []
    for target in targets:
        module, _, attribute = target.partition(":")
        commands.extend(getattr(importlib.import_module(module), attribute))
    return sorted(commands, key=lambda command: command.name)


def _source_tree_targets() -> list[str]:
    """The `bifurcation.commands` entry points ("module:attribute") declared in the pyproject.toml
    next to this package, when it runs from a source tree; [] elsewhere."""
    pyproject = Path(__file__).resolve().parents[1] / "pyproject.toml"
    try:
        import tomllib  # Python >= 3.11

        declared = tomllib.loads(pyproject.read_text())["project"]["entry-points"][ENTRY_POINT_GROUP]
    except (ImportError, OSError, ValueError, KeyError):
        return []
    return list(declared.values())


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


class _PetscOptions:
    """The command line's PETSc options in PETSc's database for one run, and which of them the
    run never read (PETSc's -options_left, which petsc4py does not expose: PetscOptionsUsed
    is called from the library through ctypes)."""

    def __init__(self, options: dict[str, str]):
        from petsc4py import PETSc

        self.options, self.database = options, PETSc.Options()
        for key, value in options.items():
            self.database.setValue(key, value)

    def unused(self) -> list[str]:
        import ctypes

        from petsc4py import PETSc

        used_option = ctypes.CDLL(PETSc.__file__).PetscOptionsUsed
        unused = []
        for key in self.options:
            used = ctypes.c_int(0)
            if used_option(None, key.encode(), ctypes.byref(used)) == 0 and not used.value:
                unused.append(key)
        return unused

    def blame(self, error: Exception) -> InputError | None:
        """A PETSc error caused by one of these options' values, as one line naming it."""
        from petsc4py import PETSc

        if not isinstance(error, PETSc.Error):
            return None
        lines = [line.strip() for line in str(error).splitlines() if line.strip()]
        for key, value in self.options.items():
            if value and any(value in line for line in lines[1:]):
                return InputError(f"-{key} {value}: {lines[-1].lstrip('[0123456789] ')} (PETSc {lines[0]})")
        return None

    def clear(self) -> None:
        for key in self.options:
            self.database.delValue(key)


def _petsc_users(commands: Sequence[Command]) -> str:
    return ", ".join(command.name for command in commands if not command.no_petsc) or "none yet"


def _check_petsc_use(options: dict[str, str], command: str, commands: Sequence[Command]) -> None:
    # An error, not a warning: a user who tunes a solver that the command does not have would
    # otherwise believe that the result reflects the setting.
    reason = next(c for c in commands if c.name == command).no_petsc
    if options and reason:
        raise InputError(f"-{next(iter(options))}: PETSc options have no effect on {command}: {reason} "
                         f"(commands that use them: {_petsc_users(commands)})")


def build_parser(commands: Sequence[Command]) -> argparse.ArgumentParser:
    parser = _Parser(prog=PROGRAM, description="Continuation and bifurcation of vibrated granular monolayers.",
                     epilog="Arguments with one dash, such as -bif_corrector_ksp_type gmres, go to PETSc's options "
                            f"database; commands whose solvers read them: {_petsc_users(commands)}.")
    subparsers = parser.add_subparsers(title="subcommands", dest="command", required=True, metavar="SUBCOMMAND")
    for command in commands:
        sub = subparsers.add_parser(command.name, help=command.help, description=command.help)
        sub.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
        files = ", ".join([f"{command.name}.json", *command.files])
        sub.add_argument("--out", type=Path, metavar="DIR", help=f"also write {files} to DIR")
        sub.add_argument("--quiet", action="store_true", help="no progress messages on stderr")
        command.add_arguments(sub)
        sub.set_defaults(run=command.run)
    return parser


class _Progress(logging.Filter):
    """Passes the progress (INFO) of this program's own loggers and only warnings and errors of
    everything else: distutils, which the JIT compiler runs, logs each gcc command line at INFO
    on the root logger (and sets the root logger's level to INFO while it compiles)."""

    def __init__(self, packages: set[str]):
        super().__init__()
        self.packages = packages

    def filter(self, record: logging.LogRecord) -> bool:
        return record.levelno >= logging.WARNING or record.name.split(".")[0] in self.packages


def _log_to_stderr(level: int, commands: Sequence[Command]) -> logging.Handler:
    packages = {"bifurcation", *(command.run.__module__.split(".")[0] for command in commands)}
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter(f"{PROGRAM}: %(message)s"))
    handler.setLevel(level)
    handler.addFilter(_Progress(packages))
    logging.getLogger().addHandler(handler)
    for package in packages:
        logging.getLogger(package).setLevel(logging.INFO)
    return handler


def _out_error(out: Path, error: OSError) -> InputError:
    return InputError(f"--out {out}: cannot write there ({error.strerror or error})")


def _check_out(out: Path) -> None:
    """Refuse an --out that cannot become a writable folder before anything is computed."""
    existing = Path(os.path.abspath(out))
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise _out_error(out, NotADirectoryError(20, "Not a directory"))
    if not os.access(existing, os.W_OK | os.X_OK):
        raise _out_error(out, PermissionError(13, "Permission denied"))


def _emit(args: argparse.Namespace, report: Report) -> None:
    if args.out is not None:
        try:
            written = [io.write_json(args.out / f"{args.command}.json", report.data)]
            for name, write in report.figures.items():
                written.append(io.write_atomic(args.out / name, write))
        except OSError as error:  # only this run's files are lost
            raise _out_error(args.out, error) from None
        log.info("wrote %s", ", ".join(str(path) for path in written))
    if args.json:
        print(io.dumps(report.data))
    else:
        print(report.summary)


def _describe(error: OSError) -> str:
    where = f": {error.filename}" if error.filename else ""
    return f"{error.strerror or error}{where}"


def main(argv: Sequence[str] | None = None) -> int:
    """Run one subcommand; returns the exit status (0; 2 for bad input, 3 for no convergence, 1 for
    a fault of the machine)."""
    # MPI is initialised inside (by dolfinx, PETSc): with the single-node settings where no launcher
    # started the process and MPI has not started yet, removed again at the end so that nothing the
    # caller starts later inherits them
    single_node = io.single_node_mpi()
    root = io.is_root()
    handler, petsc = None, None
    try:
        commands = load_commands()
        parser = build_parser(commands)
        args, unknown = parser.parse_known_args(argv)
        options = petsc_options(unknown)
        _check_petsc_use(options, args.command, commands)
        if args.out is not None:
            _check_out(args.out)
        handler = _log_to_stderr(logging.WARNING if args.quiet else logging.INFO if root else logging.CRITICAL + 1,
                                 commands)
        if options:  # PETSc is imported only when asked for
            petsc = _PetscOptions(options)
        started = time.perf_counter()
        # Trial points of the solvers may overflow on the way; results are checked for finiteness
        # and residuals instead, and the user sees one line, not numpy's warnings.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            report = jit.retrying(args.run, args)
        report.data.setdefault("timing", {})["total_s"] = time.perf_counter() - started
        if petsc is not None:
            for key in petsc.unused():
                log.warning("warning: PETSc option -%s was not used by %s (misspelt?)", key, args.command)
        if root:
            _emit(args, report)
    except (InputError, ConvergenceError, EnvironmentFault) as error:
        if root:
            print(f"{PROGRAM}: error: {error}", file=sys.stderr)
        return error.exit_status
    except OSError as error:  # not --out (those are InputErrors above): say what and where
        if root:
            print(f"{PROGRAM}: error: {_describe(error)}", file=sys.stderr)
        return EnvironmentFault.exit_status
    except MemoryError:
        # std::bad_alloc from dolfinx or PETSc arrives as a MemoryError with no message: what to do
        # is the useful line (whatever was streamed under --out before it stays there). Printed by
        # the rank that ran out, which need not be rank 0.
        print(f"{PROGRAM}: error: out of memory; use a coarser mesh (--cells, --degree) or more memory "
              f"(more nodes under mpirun)", file=sys.stderr)
        return EnvironmentFault.exit_status
    except Exception as error:
        blamed = None if petsc is None else petsc.blame(error)
        if blamed is None:
            raise
        if root:
            print(f"{PROGRAM}: error: {blamed}", file=sys.stderr)
        return blamed.exit_status
    finally:
        if handler is not None:
            logging.getLogger().removeHandler(handler)
        if petsc is not None:
            petsc.clear()
        for name in single_node:
            os.environ.pop(name, None)
    return 0
