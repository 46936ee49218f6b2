"""What every study script shares: its command line, and atomic output on MPI rank 0."""
from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path

from bifurcation import io


def run_study(name: str, doc: str, compute, plot, quick_points: int, points: int, argv=None) -> dict:
    """Command line of a study: compute(points=...) the data, plot(data) it, save both; returns the data."""
    args = _parse_arguments(name, doc, argv)
    data = compute(points=quick_points if args.quick else points)
    save(args.out, name, data, plot(data))
    return data


def _parse_arguments(name: str, doc: str, argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog=f"python3 -m studies.{name}", description=doc.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("results") / name, help=f"output folder (default results/{name})")
    parser.add_argument("--quick", action="store_true", default=bool(os.environ.get("CI")),
                        help="coarser sampling (the default when CI is set)")
    args = parser.parse_args(argv)
    logging.basicConfig(stream=sys.stderr, level=logging.INFO, format=f"{name}: %(message)s")
    return args


def save(out: Path, name: str, data: dict, figure) -> tuple[Path, Path]:
    """Write out/name.json and out/name.png (rank 0 only) and say where they are."""
    json_path, png_path = out / f"{name}.json", out / f"{name}.png"
    if io.is_root():
        io.write_json(json_path, data)
        io.write_atomic(png_path, lambda path: figure.savefig(path, format="png", dpi=150))
        print(f"{name}: wrote {json_path} and {png_path}")
    return json_path, png_path
