"""What every study script shares: its command line, and atomic output on MPI rank 0."""
from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path

from bifurcation import io


def run_study(name: str, doc: str, compute, plot, quick_points: int, points: int, argv=None) -> dict:
    """Command line of a study: compute(points=...) the data, plot(data) it, save both; returns the data.

    plot returns one matplotlib Figure (saved as NAME.png) or a dict of them by file name.
    """
    args = parse_arguments(name, doc, argv)
    data = compute(points=quick_points if args.quick else points)
    figures = plot(data)
    save(args.out, name, data, figures if isinstance(figures, dict) else {f"{name}.png": figures})
    return data


def parse_arguments(name: str, doc: str, argv=None, options=None) -> argparse.Namespace:
    """The study's --out and --quick, and whatever options(parser) adds; sets up the log."""
    parser = argparse.ArgumentParser(prog=f"python3 -m studies.{name}", description=doc.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("results") / name, help=f"output folder (default results/{name})")
    parser.add_argument("--quick", action="store_true", default=bool(os.environ.get("CI")),
                        help="coarser sampling (the default when CI is set)")
    if options is not None:
        options(parser)
    args = parser.parse_args(argv)
    # force: an imported library (dolfinx) may have given the root logger a handler already, which would
    # make basicConfig a no-op and the progress silent. Under MPI rank 0 alone speaks, as in the commands:
    # every rank logs the same progress
    logging.basicConfig(stream=sys.stderr, level=logging.INFO if io.is_root() else logging.CRITICAL + 1,
                        format=f"{name}: %(message)s", force=True)
    return args


def save(out: Path, name: str, data: dict, figures: dict) -> list[Path]:
    """Write out/NAME.json and each figure as out/FILE (rank 0 only) and say where they are."""
    paths = [out / f"{name}.json", *(out / file for file in figures)]
    if io.is_root():
        io.write_json(paths[0], data)
        for path, figure in zip(paths[1:], figures.values()):
            io.write_atomic(path, lambda temporary, figure=figure: figure.savefig(temporary, format=path.suffix[1:], dpi=150))
        print(f"{name}: wrote " + ", ".join(str(path) for path in paths))
    return paths
