"""studies.compare_legs: what it compares, and that it fails on a difference above the tolerance."""
import json

import pytest

from studies import compare_legs


def test_numbers_are_found_by_path_without_timings_and_residuals():
    data = {"f": 0.5, "points": [{"p": 2.0, "residual": 1e-17}, {"p": 3}], "ok": True, "kind": "spinodal",
            "timing": {"total_s": 1.0}, "binodal": {"error": [1e-16], "P": 2.4}}
    assert compare_legs.numbers(data) == {"/f": 0.5, "/points[0]/p": 2.0, "/points[1]/p": 3.0, "/binodal/P": 2.4}


def test_exit_status_follows_the_tolerance(tmp_path, capsys):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps({"x": 1.0, "y": [2.0, 0.0]}))
    b.write_text(json.dumps({"x": 1.0 + 4e-12, "y": [2.0, 0.0]}))
    assert compare_legs.main([str(a), str(b)]) == 1
    assert "1 differ by more than 1e-12 relative, the largest by 4.0e-12" in capsys.readouterr().out
    assert compare_legs.main(["--tolerance", "1e-11", str(a), str(b)]) == 0


def test_files_with_different_numbers_are_refused(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps({"x": 1.0}))
    b.write_text(json.dumps({"x": 1.0, "z": 2.0}))
    with pytest.raises(SystemExit, match="/z"):
        compare_legs.main([str(a), str(b)])
