"""Checkpoints: a run killed with SIGKILL mid-branch resumes and ends with the JSON of an uninterrupted run."""
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import ROOT, launch, run_env

BRANCHES = ["branches", "--dim", "1", "--length", "60", "--cells", "240", "--f-start", "0.5", "--f-stop", "0.9",
            "--step", "0.03", "--quiet"]


def _command(*args):
    return [sys.executable, "-m", "bifurcation", *args]


def _run(*args, check=True):
    done = subprocess.run(_command(*args), cwd=ROOT, env=run_env(), capture_output=True, text=True, timeout=600)
    if check:
        assert done.returncode == 0, done.stderr[-2000:]
    return done


def _kill_when(arguments, ready, timeout=300):
    """Start the command and SIGKILL it as soon as ready() holds; fails if it ended first."""
    process = subprocess.Popen(_command(*arguments), cwd=ROOT, env=run_env(), stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + timeout
    while not ready() and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert process.poll() is None, "the run ended before it could be killed"
    os.kill(process.pid, signal.SIGKILL)
    process.wait()


def _lines(path, kind):
    if not path.exists():
        return 0
    return sum(f'"type": "{kind}"' in line for line in path.read_text().splitlines())


def test_a_run_killed_at_any_moment_resumes_to_the_uninterrupted_result(tmp_path):
    whole = tmp_path / "whole"
    _run(*BRANCHES, "--out", str(whole))
    expected = json.loads((whole / "branches.json").read_text())
    assert len(expected["homogeneous"]["f"]) > 30 and len(expected["bifurcations"]) > 3
    assert len(expected["branches"]) == 2

    killed = tmp_path / "killed"
    stream = killed / "branches.jsonl"
    halves = [killed / "switched_0_0_plus.jsonl", killed / "switched_0_0_minus.jsonl"]
    # killed on the homogeneous branch after one branch point, after three, then in each switched
    # half: every run but the first resumes the one before it
    moments = [lambda: _lines(stream, "branch_point") >= 1, lambda: _lines(stream, "branch_point") >= 3,
               lambda: _lines(halves[0], "point") >= 20, lambda: _lines(halves[1], "point") >= 20]
    for number, ready in enumerate(moments):
        arguments = [*BRANCHES, "--out", str(killed)] if number == 0 else [*BRANCHES, "--resume", str(killed)]
        _kill_when(arguments, ready)
        assert not (killed / "branches.json").exists()
        assert json.loads((killed / "checkpoint" / "checkpoint.json").read_text())["branch"]["points"]
    _run(*BRANCHES, "--resume", str(killed))
    resumed = json.loads((killed / "branches.json").read_text())
    for key in ("f", "p"):
        assert np.allclose(resumed["homogeneous"][key], expected["homogeneous"][key], rtol=1e-10, atol=0)
    assert resumed["homogeneous"]["n_unstable"] == expected["homogeneous"]["n_unstable"]
    assert [b["kind"] for b in resumed["bifurcations"]] == [b["kind"] for b in expected["bifurcations"]]
    assert np.allclose([b["f"] for b in resumed["bifurcations"]], [b["f"] for b in expected["bifurcations"]],
                       rtol=0, atol=1e-10)
    assert [b["k"] for b in resumed["bifurcations"]] == pytest.approx([b["k"] for b in expected["bifurcations"]])
    assert len(resumed["branches"]) == len(expected["branches"])
    for again, once in zip(resumed["branches"], expected["branches"]):
        assert len(again["f"]) == len(once["f"]) and again["n_unstable"] == once["n_unstable"]
        assert np.allclose(again["f"], once["f"], rtol=0, atol=1e-9) and np.allclose(again["p"], once["p"], rtol=1e-8)
        assert [fold["f"] for fold in again["folds"]] == pytest.approx([fold["f"] for fold in once["folds"]], abs=1e-9)
    assert _lines(stream, "point") == len(expected["homogeneous"]["f"])
    for half, once in zip(halves, expected["branches"]):
        assert _lines(half, "point") == len(once["f"])  # each stream rewritten from its checkpoint, then continued


def test_a_run_stopped_by_max_steps_goes_on_with_resume(tmp_path):
    args = ["homogeneous-branch", "--preset", "fig2", "--gamma", "0.9", "--start", "0.3", "--stop", "0.95", "--quiet",
            "--step", "0.005"]
    whole = json.loads(_run(*args, "--json").stdout)
    _run(*args, "--max-steps", "5", "--out", str(tmp_path))
    resumed = json.loads(_run(*args, "--max-steps", "500", "--resume", str(tmp_path), "--json").stdout)
    assert resumed["stop_reason"] == "parameter bound"
    assert np.allclose([p["p"] for p in resumed["points"]], [p["p"] for p in whole["points"]], rtol=1e-12)
    assert abs(resumed["special"][0]["f"] - whole["special"][0]["f"]) < 1e-12


@pytest.mark.parametrize("change, words", [(["--gamma", "0.95"], "differs in gamma"), ([], "no checkpoint")])
def test_resume_refuses_another_run(tmp_path, change, words):
    args = ["homogeneous-branch", "--start", "0.3", "--stop", "0.5", "--quiet"]
    folder = tmp_path / "run"
    if change:
        _run(*args, "--out", str(folder))
    done = _run(*args, *change, "--resume", str(folder), check=False)
    assert done.returncode == 2 and words in done.stderr and len(done.stderr.strip().splitlines()) == 1


@pytest.mark.mpirun
def test_parallel_checkpoint_resumes_on_its_ranks_and_refuses_others(tmp_path):
    args = ["branches", "--length", "40", "--cells", "80", "--f-start", "0.8", "--f-stop", "0.84", "--quiet"]
    mpirun = ["mpirun", "--allow-run-as-root", "--oversubscribe", "-n", "2"]
    launch([*mpirun, *_command(*args, "--max-steps", "3", "--out", str(tmp_path))], cwd=ROOT, env=run_env(),
           check=True, capture_output=True, timeout=600)
    refused = _run(*args, "--resume", str(tmp_path), check=False)
    assert refused.returncode == 2 and "written by 2 MPI rank(s)" in refused.stderr
    done = launch([*mpirun, *_command(*args, "--resume", str(tmp_path), "--json")], cwd=ROOT, env=run_env(),
                  capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    whole = json.loads(_run(*args, "--json").stdout)
    resumed = json.loads(done.stdout)
    assert resumed["stop_reason"] == "parameter bound"
    assert np.allclose(resumed["homogeneous"]["f"], whole["homogeneous"]["f"], rtol=1e-10)
    assert np.allclose([b["f"] for b in resumed["bifurcations"]], [b["f"] for b in whole["bifurcations"]], atol=1e-10)
