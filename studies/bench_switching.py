"""Benchmark: the full 1D branch-switching run and the PDE's work-precision against the area rule.

Run: fig3, Gamma = 0.9, L = 100, 400 P1 cells. The homogeneous branch from f = 0.5 to 0.95 with
its branch points, then both switched branches of the first one to f = 0.97, stability at every
point (`forms.phase_separated.follow`). A warm-up run compiles the forms (JIT cache); the
figures are medians over `--repeats` runs: seconds for the homogeneous and the switched
branches, split into assembly, factorisation, linear solves, eigen-solves (with their assembly)
and the rest (Python), and the numbers of steps and Newton iterations.

Work-precision: |P - P*| and |f_gas - f_gas*| at f = 0.8 (L = 200) for P1 and P2 on refined
meshes against the seconds of the Newton solve there (`studies.pde_vs_area_rule.one_length`).
Prints one JSON object.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from bifurcation import io
from bifurcation.continuation import ContinuationSettings, continuation
from bifurcation.eigen import StabilitySolver
from forms import phase_separated as ps
from forms.parameters import preset
from forms.spatial import Domain, spatial_model
from studies.pde_vs_area_rule import one_length


def _split(branch) -> dict:
    s = branch.seconds
    eigen = s.get("eigen_eigen", 0.0) + s.get("eigen_assemble", 0.0)
    inside = s["assemble"] + s["factor"] + s["solve"] + eigen
    # the eigen-solves run inside the continuation loop, so their time is part of its total
    return {"assembly": s["assemble"], "factorisation": s["factor"], "solves": s["solve"], "eigen": eigen,
            "python": s["total"] - inside, "total": s["total"]}


def full_run() -> dict:
    model = spatial_model(preset("fig3"), Domain(1, "interval", 100.0, None, 400, 1), 0.5)
    stability = StabilitySolver(model.problem, ps.STABILITY)
    started = time.perf_counter()
    homogeneous = continuation(model.problem, "f", (0.5, 0.95), ContinuationSettings(step=0.05, max_step=0.05),
                               stability=stability, keep_event_states=True)
    middle = time.perf_counter()
    branches = ps.follow(model, homogeneous.branch_points[0], (0.5, 0.97))
    finished = time.perf_counter()
    stability.destroy()
    return {
        "seconds": finished - started,
        "homogeneous": {"seconds": middle - started, "points": len(homogeneous.points),
                        "branch_points": len(homogeneous.branch_points), "split": _split(homogeneous),
                        "newton_iterations": sum(p.newton_iterations for p in homogeneous.points)},
        "switched": [{"points": len(b.rows), "newton_iterations": sum(p.newton_iterations for p in b.branch.points),
                      "eigen_solves": b.branch.counts.get("eigen_solves", 0), "split": _split(b.branch),
                      "folds": b.folds} for b in branches],
        "switched_seconds": finished - middle,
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
