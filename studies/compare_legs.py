"""The numbers the Debian 12 and Debian 13 legs must agree on, to 1e-12 relative.

`python3 -m studies.compare_legs` prints, as one JSON object, the Bratu fold (studies.verify_bratu
--fold-only), the engine's spinodal (`granular-bif homogeneous-branch --preset fig2 --gamma 0.9
--start 0.3 --stop 0.95 --json`) and one binodal (`granular-bif binodal --gamma 0.9 --json`), each
from the command a user runs. `python3 -m studies.compare_legs A.json B.json` compares every
number of two such files (or of two phase-diagram.json files), prints the largest relative
difference and exits with status 1 if it exceeds the tolerance. Timings, and residuals and error
estimates (round-off, whose digits are noise), are left out.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TOLERANCE = 1e-12
NOT_COMPARED = {"timing", "residual", "area_residual", "error"}


def _json_of(*command: str) -> dict:
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, check=True)
    return json.loads(done.stdout)


def compute() -> dict:
    granular_bif = str(Path(sys.executable).parent / "granular-bif")
    bratu = _json_of(sys.executable, "-m", "studies.verify_bratu", "--fold-only")
    branch = _json_of(granular_bif, "homogeneous-branch", "--preset", "fig2", "--gamma", "0.9", "--start", "0.3",
                      "--stop", "0.95", "--json")
    (spinodal,) = [point for point in branch["special"] if point["kind"] == "spinodal"]
    binodal = _json_of(granular_bif, "binodal", "--gamma", "0.9", "--json")
    return {
        "bratu_fold_lambda": bratu["fold_lambda"],
        "spinodal_f": spinodal["f"],
        "spinodal_p": spinodal["p"],
        "binodal_P": binodal["P"],
        "binodal_f_gas": binodal["f_gas"],
    }


def numbers(data, path: str = "") -> dict[str, float]:
    """Every number in a JSON document by its path, those under NOT_COMPARED names left out."""
    if isinstance(data, dict):
        return {key: value for name, item in data.items() if name not in NOT_COMPARED
                for key, value in numbers(item, f"{path}/{name}").items()}
    if isinstance(data, list):
        return {key: value for i, item in enumerate(data) for key, value in numbers(item, f"{path}[{i}]").items()}
    if isinstance(data, (int, float)) and not isinstance(data, bool):
        return {path: float(data)}
    return {}


def relative_differences(a: dict, b: dict) -> dict[str, float]:
    x, y = numbers(a), numbers(b)
    if x.keys() != y.keys():
        raise SystemExit(f"the two files do not hold the same numbers: {sorted(x.keys() ^ y.keys())[:5]}")
    return {key: abs(x[key] - y[key]) / max(abs(x[key]), abs(y[key])) if x[key] != y[key] else 0.0 for key in x}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python3 -m studies.compare_legs", description=__doc__.split("\n\n")[0])
    parser.add_argument("files", nargs="*", type=Path, help="two JSON files to compare (none: compute and print)")
    parser.add_argument("--tolerance", type=float, default=TOLERANCE)
    args = parser.parse_args(argv)
    if not args.files:
        print(json.dumps(compute(), indent=1))
        return 0
    if len(args.files) != 2:
        parser.error("give two files to compare, or none")
    a, b = (json.loads(path.read_text()) for path in args.files)
    differences = relative_differences(a, b)
    worst = max(differences, key=differences.get)
    shown = differences if len(differences) <= 10 else {worst: differences[worst]}
    for key, difference in shown.items():
        print(f"{key}: {numbers(a)[key]!r} vs {numbers(b)[key]!r}, relative difference {difference:.1e}")
    above = sum(difference > args.tolerance for difference in differences.values())
    print(f"{len(differences)} numbers, {above} differ by more than {args.tolerance:g} relative, "
          f"the largest by {differences[worst]:.1e}")
    return 0 if differences[worst] <= args.tolerance else 1


if __name__ == "__main__":
    sys.exit(main())
