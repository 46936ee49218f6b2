"""Benchmark: the area rule and the phase diagram, with a work-precision table.

Printed: the whole phase diagram (the fig3 model and its two variants, 100 values of
Gamma each) in seconds of compute after start-up; one `binodal` call (one Gamma); the whole
`granular-bif binodal --gamma 0.9` process, start-up and imports included (median wall and
CPU time of 7 runs; the target is 0.15 s on an idle machine); and, for
each tanh-sinh level, the nodes of the area integral, the error of (P*, zeta_g - 1) against
the finest level and the time of a 100-Gamma binodal curve.
"""
from __future__ import annotations

import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from forms.area_rule import AreaRuleSettings, binodal
from forms.parameters import preset
from forms.phase_diagram import gamma_samples, phase_diagram


def _timed(function, repeat: int = 3) -> tuple[float, object]:
    best, result = float("inf"), None
    for _ in range(repeat):
        start = time.perf_counter()
        result = function()
        best = min(best, time.perf_counter() - start)
    return best, result


def _process_times(command: list[str], runs: int = 7) -> tuple[float, float]:
    """Median wall and CPU (user + system) seconds of a whole process."""
    walls, cpus = [], []
    for _ in range(runs):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        start = time.perf_counter()
        subprocess.run(command, check=True, capture_output=True)
        walls.append(time.perf_counter() - start)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpus.append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
    return statistics.median(walls), statistics.median(cpus)


def main() -> dict:
    params = preset("fig3")
    phase_diagram(params, points=5)  # warm-up: imports, first calls
    diagram_s, diagram = _timed(lambda: phase_diagram(params, points=100))
    single_s, _ = _timed(lambda: binodal(params, 0.9), repeat=10)
    print("phase diagram, fig3 preset: 3 binodals + spinodal + critical point, 100 Gamma each")
    print(f"  whole diagram          : {diagram_s:8.3f} s")
    print(f"  one binodal (Gamma=0.9): {1e3 * single_s:8.2f} ms")
    process_wall, process_cpu = _process_times([str(Path(sys.executable).parent / "granular-bif"), "binodal", "--gamma", "0.9"])
    print(f"  `granular-bif binodal --gamma 0.9` process: {1e3 * process_wall:6.0f} ms wall, {1e3 * process_cpu:6.0f} ms CPU"
          " (medians of 7 runs; target 150 ms wall on an idle machine)")

    gamma = gamma_samples(params, diagram.critical.gamma, 100)
    moderate = gamma < diagram.critical.gamma - 1e-3  # away from the ill-conditioned critical end
    reference = binodal(params, gamma, AreaRuleSettings(level=8))
    rows = []
    print("  work-precision (100 Gamma values, max relative error against level 8):")
    print("    level  nodes   error P*   error eps_g   error near Gamma_c   time [s]")
    for level in range(1, 7):
        seconds, result = _timed(lambda: binodal(params, gamma, AreaRuleSettings(level=level)), repeat=1)
        error_P = np.abs(result.P / reference.P - 1)
        error_eps = np.abs(result.eps_gas / reference.eps_gas - 1)
        rows.append({"level": level, "nodes": 7 * 2**level + 1, "error_P": float(error_P[moderate].max()),
                     "error_eps": float(error_eps[moderate].max()),
                     "error_near_critical": float(np.maximum(error_P, error_eps)[~moderate].max()), "seconds": seconds})
        row = rows[-1]
        print(f"    {level:5d}  {row['nodes']:5d}   {row['error_P']:.2e}   {row['error_eps']:.2e}"
              f"      {row['error_near_critical']:.2e}           {seconds:.3f}")
    return {"diagram_s": diagram_s, "binodal_ms": 1e3 * single_s, "binodal_process_ms": 1e3 * process_wall,
            "binodal_process_cpu_ms": 1e3 * process_cpu, "work_precision": rows}


if __name__ == "__main__":
    main()
