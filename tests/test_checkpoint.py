"""Checkpoints: a run killed with SIGKILL mid-branch resumes and ends with the JSON of an uninterrupted run."""
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import ROOT, run_env

BRANCHES = ["branches", "--dim", "1", "--length", "60", "--cells", "240", "--f-start", "0.5", "--f-stop", "0.9",
            "--step", "0.01", "--quiet"]


def _command(*args):
    return [sys.executable, "-m", "bifurcation", *args]


def _run(*args, check=True):
    done = subprocess.run(_command(*args), cwd=ROOT, env=run_env(), capture_output=True, text=True, timeout=600)
    if check:
        assert done.returncode == 0, done.stderr[-2000:]
    return done


def test_killed_branches_run_resumes_to_the_uninterrupted_result(tmp_path):
    whole = tmp_path / "whole"
    _run(*BRANCHES, "--out", str(whole))
    expected = json.loads((whole / "branches.json").read_text())
    assert len(expected["homogeneous"]["f"]) > 30 and expected["bifurcations"]

    killed = tmp_path / "killed"
    process = subprocess.Popen(_command(*BRANCHES, "--out", str(killed)), cwd=ROOT, env=run_env(),
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300
    # killed after the first branch point: the resumed run must switch there from what the checkpoint kept
    stream_file = killed / "branches.jsonl"
    while (not stream_file.exists() or '"type": "branch_point"' not in stream_file.read_text()) \
            and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert process.poll() is None, "the run ended before it could be killed"
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    assert not (killed / "branches.json").exists()
    before = (killed / "checkpoint" / "checkpoint.json").read_text()
    assert json.loads(before)["branch"]["points"]  # what was written before the kill is whole

    _run(*BRANCHES, "--resume", str(killed))
    resumed = json.loads((killed / "branches.json").read_text())
    for key in ("f", "p"):
        assert np.allclose(resumed["homogeneous"][key], expected["homogeneous"][key], rtol=1e-10, atol=0)
    assert resumed["homogeneous"]["n_unstable"] == expected["homogeneous"]["n_unstable"]
    assert [b["kind"] for b in resumed["bifurcations"]] == [b["kind"] for b in expected["bifurcations"]]
    assert np.allclose([b["f"] for b in resumed["bifurcations"]], [b["f"] for b in expected["bifurcations"]],
                       rtol=0, atol=1e-10)
    assert len(resumed["branches"]) == len(expected["branches"]) == 2  # switched from the restored branch point
    for again, once in zip(resumed["branches"], expected["branches"]):
        assert np.allclose(again["p"], once["p"], rtol=1e-8) and again["folds"] and once["folds"]
        assert abs(again["folds"][0]["f"] - once["folds"][0]["f"]) < 1e-9
    stream = [json.loads(line) for line in (killed / "branches.jsonl").read_text().splitlines()]
    assert sum(record["type"] == "point" for record in stream) == len(expected["homogeneous"]["f"])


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


def test_parallel_checkpoint_resumes_on_its_ranks_and_refuses_others(tmp_path):
    args = ["branches", "--length", "40", "--cells", "80", "--f-start", "0.8", "--f-stop", "0.84", "--quiet"]
    mpirun = ["mpirun", "--allow-run-as-root", "--oversubscribe", "-n", "2"]
    subprocess.run([*mpirun, *_command(*args, "--max-steps", "3", "--out", str(tmp_path))], cwd=ROOT, env=run_env(),
                   check=True, capture_output=True, timeout=600)
    refused = _run(*args, "--resume", str(tmp_path), check=False)
    assert refused.returncode == 2 and "written by 2 MPI rank(s)" in refused.stderr
    done = subprocess.run([*mpirun, *_command(*args, "--resume", str(tmp_path), "--json")], cwd=ROOT, env=run_env(),
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    whole = json.loads(_run(*args, "--json").stdout)
    resumed = json.loads(done.stdout)
    assert resumed["stop_reason"] == "parameter bound"
    assert np.allclose(resumed["homogeneous"]["f"], whole["homogeneous"]["f"], rtol=1e-10)
    assert np.allclose([b["f"] for b in resumed["bifurcations"]], [b["f"] for b in whole["bifurcations"]], atol=1e-10)
