"""The homogeneous granular branch on the engine against the independent 0D solver."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bifurcation.continuation import ContinuationSettings, continuation
from conftest import run_env
from forms.homogeneous import homogeneous_state, negative_compressibility
from forms.homogeneous_branch import homogeneous_problem, spinodal_test
from forms.parameters import preset

PARAMS = preset("fig2", gamma=0.9)
SPINODAL = negative_compressibility(PARAMS, 0.9)[0][0]


def test_branch_in_f_matches_the_0d_solver_and_finds_the_spinodal():
    branch = continuation(homogeneous_problem(PARAMS, 0.2), "f", (0.2, 0.95), ContinuationSettings(step=0.02),
                          events=[spinodal_test("f")])
    f, p = branch.values("f"), branch.values("p")
    reference = homogeneous_state(PARAMS, f)
    assert np.max(np.abs(p / reference.p - 1)) < 1e-11
    assert np.max(np.abs(branch.values("T_h") / reference.T_h - 1)) < 1e-11
    assert np.max(np.abs(branch.values("E_v") / reference.E_v - 1)) < 1e-11
    (event,) = branch.events
    assert event.kind == "spinodal" and abs(event.value - SPINODAL) < 1e-10


def test_spinodal_is_a_fold_with_the_pressure_as_parameter():
    problem = homogeneous_problem(PARAMS, 0.3, unknown="f")
    lnP = problem.get_parameter("lnP")
    branch = continuation(problem, "lnP", (lnP, lnP + 3), ContinuationSettings(step=0.02), events=[spinodal_test("lnP", "f")])
    (event,) = branch.events
    assert abs(event.record["functionals"]["filling"] - SPINODAL) < 1e-10
    # p(f) has its maximum there: past the fold P falls while f keeps rising
    assert np.all(np.diff(branch.values("lnP")[event.index + 1:]) < 0)
    assert np.all(np.diff(branch.values("filling")) > 0)


def test_spinodal_in_gamma_at_fixed_f():
    branch = continuation(homogeneous_problem(PARAMS, 0.6, 0.7), "gamma", (0.7, 2.0), ContinuationSettings(step=0.02),
                          events=[spinodal_test("gamma")])
    (event,) = branch.events
    assert abs(negative_compressibility(PARAMS, event.value)[0][0] - 0.6) < 1e-9
    reference = homogeneous_state(PARAMS, 0.6, branch.values("gamma"))
    assert np.max(np.abs(branch.values("p") / reference.p - 1)) < 1e-11


def _cli(*args):
    command = [str(Path(sys.executable).parent / "granular-bif"), "homogeneous-branch", *args]
    return subprocess.run(command, capture_output=True, text=True, env=run_env(), timeout=120)


def test_cli_json_plot_and_stream(tmp_path):
    run = _cli("--preset", "fig2", "--gamma", "0.9", "--start", "0.5", "--stop", "0.9", "--json", "--out", str(tmp_path))
    assert run.returncode == 0, run.stderr
    data = json.loads(run.stdout)
    assert data["param"] == "f"
    assert {"f", "gamma", "p", "T_h", "E_v"} <= set(data["points"][0])
    assert data["points"][0]["f"] == 0.5 and data["points"][-1]["f"] == 0.9
    (special,) = data["special"]
    assert special["kind"] == "spinodal" and abs(special["f"] - SPINODAL) < 1e-10
    assert (tmp_path / "homogeneous-branch.png").read_bytes()[:4] == b"\x89PNG"
    assert json.loads((tmp_path / "homogeneous-branch.json").read_text()) == data
    lines = [json.loads(line) for line in (tmp_path / "homogeneous-branch.jsonl").read_text().splitlines()]
    assert sum(line["type"] == "point" for line in lines) == len(data["points"])


@pytest.mark.parametrize("args, option", [(["--param", "gamma", "--start", "0.5"], "--start"),
                                          (["--start", "1.2"], "--start"), (["--f", "1.5", "--param", "gamma"], "--f"),
                                          (["--step", "-1"], "--step")])
def test_cli_bad_input_exits_2(args, option):
    run = _cli(*args)
    assert run.returncode == 2 and option in run.stderr and "Traceback" not in run.stderr
    assert len(run.stderr.strip().splitlines()) == 1
