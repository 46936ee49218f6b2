"""Benchmark: the 1D diagram of a box to depth 2, `granular-bif diagram`'s run.

Run: fig3, Gamma = 0.9, L = 100, 408 P1 cells (4 per diameter, a multiple of 1..4), n = 1 to 4,
each n-front branch followed to f = 0.97 (`forms.diagram.diagram`). A warm-up run compiles the
forms (JIT cache); the figures are medians over `--repeats` runs of the wall time and its split:
continuation (the homogeneous branches and the sub-box branches), eigen (the eigen-solves on the
whole box, assembly included), switching (entering the sub-box branches) and unfolding (the maps,
the fronts' count), and the process's CPU seconds (which a machine shared with other work
inflates less than the wall time). Prints one JSON object.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from bifurcation import io
from forms.diagram import DiagramSettings, default_cells, diagram
from forms.parameters import preset
from forms.spatial import Domain

SPLIT = ("continuation_s", "eigen_s", "switching_s", "unfolding_s", "total_s")
TIMES = (*SPLIT, "cpu_s")


def one_run() -> dict:
    cpu = time.process_time()
    domain = Domain(1, "interval", 100.0, None, default_cells(100.0, 4), 1)
    result = diagram(preset("fig3"), domain, DiagramSettings(depth=2, fronts=4))
    points = sum(len(b.points["f"]) for b in result.followed())
    return {**{key: result.timing[key] for key in SPLIT}, "cpu_s": time.process_time() - cpu,
            "branches": len(result.branches), "points": points}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    one_run()  # warm-up: JIT
    runs = [one_run() for _ in range(args.repeats)]
    report = {"diagram_L100_depth2": {f"{key}_median": float(np.median([run[key] for run in runs])) for key in TIMES}
              | {"branches": runs[-1]["branches"], "points_on_the_box": runs[-1]["points"], "repeats": args.repeats}}
    if io.is_root():
        print(io.dumps(report))


if __name__ == "__main__":
    main()
