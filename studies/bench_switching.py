"""Benchmark: the full 1D branch-switching run and the PDE's work-precision against the area rule.

Run: fig3, Gamma = 0.9, L = 100, 400 P1 cells. The homogeneous branch from f = 0.5 to 0.95 with
its branch points, then both switched branches of the first one to f = 0.97, stability at every
point: `forms.branches.branches`, the run of `granular-bif branches` (its continuation step and
eigenvalue window). A warm-up run compiles the forms (JIT cache); the
figures are medians over `--repeats` runs: seconds for the homogeneous and the switched
branches, split into assembly, factorisation, linear solves, eigen-solves (with their assembly)
and the rest (Python), and the numbers of steps and Newton iterations.

Work-precision: |P - P*| and |f_gas - f_gas*| at f = 0.8 (L = 200) for P1 and P2 on refined
meshes against the seconds of the Newton solve there (`studies.pde_vs_area_rule.one_length`).
Prints one JSON object.
"""
from __future__ import annotations

import argparse

import numpy as np

from bifurcation import io
from forms.branches import BranchesSettings, branches
from forms.parameters import preset
from forms.spatial import Domain
from studies.pde_vs_area_rule import one_length

# the continuation's seconds by what they were spent on (`forms.branches` splits them so)
SPLIT = ("assembly_s", "factorisation_s", "solves_s", "eigen_s", "python_s", "continuation_s")


def full_run() -> dict:
    result = branches(preset("fig3"), Domain(1, "interval", 100.0, None, 400, 1),
                      BranchesSettings(f_start=0.5, f_stop=0.95, switch_stop=0.97))
    timing = result.timing
    return {
        "seconds": timing["total_s"],
        "homogeneous": {"seconds": timing["setup_s"] + timing["continuation_s"], "points": len(result.homogeneous),
                        "branch_points": len(result.branch_points), "split": {key: timing[key] for key in SPLIT},
                        "newton_iterations": sum(p.newton_iterations for p in result.homogeneous)},
        "switched": [{"points": len(b.record["f"]), "newton_iterations": b.record["newton_iterations"],
                      "eigen_solves": b.record["counts"].get("eigen_solves", 0),
                      "split": b.record["timing"], "folds": b.record["folds"]} for b in result.followed],
        "switched_seconds": timing["switched_branches_s"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    full_run()  # warm-up: JIT
    runs = [full_run() for _ in range(args.repeats)]
    median = lambda values: float(np.median(values))
    report = {
        "full_1d_run": {
            "seconds_median": median([run["seconds"] for run in runs]),
            "homogeneous_seconds_median": median([run["homogeneous"]["seconds"] for run in runs]),
            "switched_seconds_median": median([run["switched_seconds"] for run in runs]),
            "last_run": runs[-1],
        },
        "work_precision_L200": one_length(preset("fig3"), 200.0)["rows"],
    }
    if io.is_root():
        print(io.dumps(report))


if __name__ == "__main__":
    main()
