"""The project's documentation against the code: its links resolve inside the repository, its
Python blocks compile (the README's runs), and every command it shows is one that the program's
own parser (or the study's) accepts, so that a renamed option or subcommand fails here."""
import argparse
import importlib
import re
import shlex
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
# options of the other programs that the documents show: mpirun's, venv's, srun's and sbatch's
FOREIGN = {"--allow-run-as-root", "--oversubscribe", "--system-site-packages", "--mpi", "--ntasks", "--time"}

FENCE = re.compile(r"^```[^\n]*\n(.*?)^```", re.S | re.M)
PROGRAM = re.compile(r"(?:\S*/)?granular-bif(?=\s|$)|python3? -m bifurcation(?=\s|$)")
STUDY = re.compile(r"(?:python3? -m )?studies\.(\w+)")
PARSE_ARGS = argparse.ArgumentParser.parse_args


def _code(text: str) -> list[str]:
    """The document's code: fenced blocks, indented blocks (4 spaces after a blank line) and inline
    spans (which may run over a line break), as lines of shell or Python."""
    pieces = [block for block in FENCE.findall(text)]
    prose = FENCE.sub("", text)
    pieces += [span.replace("\n", " ") for span in re.findall(r"`([^`]+)`", prose)]
    block, previous = [], ""
    for line in prose.splitlines():
        if line.startswith("    ") and (block or not previous.strip()):
            block.append(line[4:])
        elif block:
            pieces.append("\n".join(block))
            block = []
        previous = line
    pieces.append("\n".join(block))
    # a shell command continued over lines ("\" at the end) is one command
    return [line for piece in pieces for line in re.sub(r"\\\n\s*", " ", piece).splitlines()]


def _arguments(line: str, start: int) -> list[str]:
    """The shell words after position `start` of `line`, up to a comment or the end of the command."""
    try:
        words = shlex.split(line[start:], comments=True)
    except ValueError:  # an unbalanced quote in prose
        words = line[start:].split()
    for i, word in enumerate(words):
        if word in ("|", "&&", ";", ">", "2>", "||") or word.endswith(";"):
            return words[:i]
    return words


def _commands():
    """(document, argv) for every granular-bif command the documents show with a subcommand."""
    for path in DOCS:
        for line in _code(path.read_text()):
            for match in PROGRAM.finditer(line):
                argv = _arguments(line, match.end())
                if argv and not argv[0].startswith(("...", "<", "-")):
                    yield path.relative_to(ROOT), argv


def _studies():
    """(document, study, argv) for every `studies.NAME [options]` the documents show."""
    for path in DOCS:
        for line in _code(path.read_text()):
            for match in STUDY.finditer(line):
                argv = _arguments(line, match.end())
                cut = next((i for i, word in enumerate(argv) if PROGRAM.match(word) or "studies." in word), len(argv))
                yield path.relative_to(ROOT), match.group(1), argv[:cut]


class _Parsed(Exception):
    def __init__(self, parser, namespace):
        super().__init__()
        self.parser, self.namespace = parser, namespace


def _study_parser(monkeypatch, name: str, argv: list[str]):
    """The study's argparse parser and argv parsed by it, without running the study: its main()
    stops as soon as the arguments are parsed."""
    module = importlib.import_module(f"studies.{name}")

    def stop(parser, args=None, namespace=None):
        raise _Parsed(parser, PARSE_ARGS(parser, args, namespace))

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", stop)
    monkeypatch.setattr(sys, "argv", [f"studies.{name}", *argv])
    with pytest.raises(_Parsed) as parsed:
        module.main()
    return parsed.value.parser


def _options(parser) -> set[str]:
    return {option for action in parser._actions for option in action.option_strings}


def _subparsers(parser) -> dict:
    (action,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return action.choices


@pytest.fixture(scope="module")
def parser():
    from bifurcation.cli import build_parser, load_commands

    return build_parser(load_commands())


def test_the_extraction_finds_the_examples():
    # so that the tests below cannot pass by finding nothing: the README's block of examples
    readme = ROOT / "README.md"
    shown = [argv for path, argv in _commands() if path == readme.relative_to(ROOT)]
    assert ["homogeneous", "--preset", "fig2", "--f", "0.8", "--gamma", "0.9"] in shown
    assert ["branches", "--dim", "2", "--length", "40", "--cells", "80"] in shown  # the one after mpirun
    assert ("README.md", "fig1", ["--out", "results/fig1"]) in [(str(p), s, a) for p, s, a in _studies()]


def test_every_link_resolves_inside_the_repository():
    for path in DOCS:
        for target in re.findall(r"\]\(([^)\s]+)\)", FENCE.sub("", path.read_text())):
            if re.match(r"[a-z]+:", target) or target.startswith("#"):
                continue
            resolved = (path.parent / target.split("#")[0]).resolve()
            assert resolved.is_relative_to(ROOT) and resolved.exists(), f"{path.relative_to(ROOT)} links {target}"


def test_every_python_block_compiles_and_the_readme_example_runs():
    for path in DOCS:
        for code in re.findall(r"^```python\n(.*?)^```", path.read_text(), re.S | re.M):
            compile(code, str(path), "exec")
    (code,) = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), re.S)
    scope = {}
    exec(code, scope)
    from forms.homogeneous import pressure_slope

    # what its comment says: negative compressibility at f = 0.9, not at f = 0.3
    assert float(pressure_slope(scope["params"], f=0.9)) < 0 < float(pressure_slope(scope["params"], f=0.3))


def test_every_command_shown_is_accepted_by_the_parser(parser):
    from bifurcation.cli import _check_petsc_use, load_commands, petsc_options

    commands = load_commands()
    shown = list(_commands())
    assert len(shown) > 20
    for path, argv in shown:
        try:
            args, unknown = parser.parse_known_args(argv)
            _check_petsc_use(petsc_options(unknown), args.command, commands)
        except Exception as error:
            pytest.fail(f"{path}: granular-bif {shlex.join(argv)}: {error}")


def test_every_study_shown_exists_and_accepts_its_options(monkeypatch):
    shown = list(_studies())
    assert len(shown) > 10
    for path, name, argv in shown:
        try:
            _study_parser(monkeypatch, name, argv)
        except (ImportError, SystemExit) as error:  # argparse exits with status 2
            pytest.fail(f"{path}: studies.{name} {shlex.join(argv)}: {error!r}")


def test_every_option_named_is_one_the_program_or_a_study_has(parser, monkeypatch):
    known = set(FOREIGN) | _options(parser)
    for sub in _subparsers(parser).values():
        known |= _options(sub)
    for name in {name for _, name, _ in _studies()}:
        known |= _options(_study_parser(monkeypatch, name, []))
    for path in DOCS:
        text = FENCE.sub("", path.read_text()) + "\n".join(FENCE.findall(path.read_text()))
        for option in re.findall(r"(?<![\w-])--[a-z][a-z0-9-]*", text):
            assert option in known, f"{path.relative_to(ROOT)} names {option}, which no parser has"
