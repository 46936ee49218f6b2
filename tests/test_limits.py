"""Runs that cannot fit are refused up front, and running out of memory anyway ends in one line."""
import subprocess
import sys
from pathlib import Path

import pytest

from bifurcation.errors import InputError
from conftest import run_env


@pytest.mark.mpi
@pytest.mark.parametrize("shape, length, cells, degree", [("interval", 100.0, 400, 2), ("rectangle", 30.0, 40, 1),
                                                         ("rectangle", 20.0, 16, 2), ("half-disk", 30.0, 40, 1),
                                                         ("quarter-disk", 40.0, 40, 2)])
def test_the_unknowns_are_estimated_before_meshing(comm, shape, length, cells, degree):
    from bifurcation import _compat
    from forms.spatial import Domain

    domain = Domain(1 if shape == "interval" else 2, shape, length, None, cells, degree)
    V = _compat.function_space(domain.build(comm), ("Lagrange", degree))
    counted = V.dofmap.index_map.size_global
    if shape in ("interval", "rectangle"):  # structured meshes: the count is exact
        assert domain.estimated_unknowns() == counted
    else:  # gmsh's cells are only near the requested size
        assert domain.estimated_unknowns() == pytest.approx(counted, rel=0.1)


@pytest.mark.mpi
def test_a_mesh_that_cannot_fit_is_refused_before_it_is_built(comm):
    from forms.spatial import Domain

    with pytest.raises(InputError, match=r"--cells 100000 .* GB"):
        Domain(2, "rectangle", 20.0, None, 100000, 1).build(comm)


@pytest.mark.parametrize("args", [["--dim", "2", "--cells", "100000"],
                                  ["--dim", "2", "--domain", "disk", "--length", "20", "--cells", "20000"]])
def test_the_command_refuses_it_in_one_line(args):
    run = subprocess.run([str(Path(sys.executable).parent / "granular-bif"), "branches", *args],
                         capture_output=True, text=True, env=run_env(), timeout=60)
    assert run.returncode == 2
    (line,) = run.stderr.strip().splitlines()
    assert "--cells" in line and "GB" in line and "available" in line


def test_running_out_of_memory_exits_1_with_one_line(monkeypatch, capsys):
    import forms.homogeneous
    from bifurcation.cli import main

    def exhausted(*args, **kwargs):  # what std::bad_alloc becomes on the way through pybind11
        raise MemoryError()

    monkeypatch.setattr(forms.homogeneous, "homogeneous_state", exhausted)
    assert main(["homogeneous"]) == 1
    captured = capsys.readouterr()
    assert captured.out == ""
    (line,) = captured.err.strip().splitlines()
    assert "out of memory" in line and "--cells" in line


def _branches(*args):
    return subprocess.run([str(Path(sys.executable).parent / "granular-bif"), "branches", *args],
                          capture_output=True, text=True, env=run_env(), timeout=120)


def test_a_gamma_whose_unstable_band_the_mesh_cannot_resolve_stops_in_one_line():
    # next to Gamma_1 = 0.6 the gas is unstable down to wavelengths of 0.01 particle diameters
    run = _branches("--gamma", "0.601", "--no-switch")
    assert run.returncode == 3
    (line,) = run.stderr.strip().splitlines()
    assert "already at --f-start 0.5" in line and "needs --cells" in line and "nan" not in line.lower()


def test_the_stated_limit_is_where_the_run_can_go():
    # one cell per diameter resolves wavelengths down to 10: at Gamma = 0.7 the band passes that
    # within the range; the run up to the stated limit is accepted
    run = _branches("--gamma", "0.7", "--cells", "100", "--no-switch", "--f-stop", "0.95")
    assert run.returncode == 3
    (line,) = run.stderr.strip().splitlines()
    limit = float(line.split("--f-stop ")[1].split(")")[0])
    assert 0.5 < limit < 0.95
    from forms.parameters import preset
    from forms.spatial import marginal_k2

    assert float(marginal_k2(preset("fig3", gamma=0.7), [limit])[0]) == pytest.approx((2 * 3.141592653589793 / 10) ** 2,
                                                                                       rel=1e-6)
    below = _branches("--gamma", "0.7", "--cells", "100", "--no-switch", "--f-stop", f"{limit - 1e-6:.8f}",
                      "--max-steps", "2", "--json")
    assert below.returncode == 0, below.stderr

