"""The command line as a user meets it: subprocesses, exit codes, stdout and stderr."""
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import launch, run_env
from forms.homogeneous import homogeneous_state
from forms.parameters import preset

KEYS = {"f", "gamma", "p", "T_h", "E_v", "T_v", "residual"}


def granular_bif(*args, mpi_ranks=None):
    command = [str(Path(sys.executable).parent / "granular-bif"), *args]
    if mpi_ranks:
        command = ["mpirun", "--allow-run-as-root", "--oversubscribe", "-n", str(mpi_ranks), *command]
    return launch(command, capture_output=True, text=True, env=run_env(), timeout=120)


def test_homogeneous_json_matches_the_library():
    run = granular_bif("homogeneous", "--preset", "fig2", "--f", "0.7", "--gamma", "1.1", "--json")
    assert run.returncode == 0, run.stderr
    lines = run.stdout.strip().splitlines()
    assert len(lines) == 1
    data = json.loads(lines[0])
    assert KEYS <= set(data)
    state = homogeneous_state(preset("fig2", gamma=1.1), 0.7)
    for key in ("p", "T_h", "E_v", "T_v"):
        assert data[key] == pytest.approx(float(getattr(state, key)), rel=1e-15)
    assert data["residual"] < 1e-12
    assert data["f"] == 0.7 and data["gamma"] == 1.1


def test_human_summary_and_module_entry_point():
    run = subprocess.run([sys.executable, "-m", "bifurcation", "homogeneous", "--f", "0.9"],
                         capture_output=True, text=True, env=run_env(), timeout=60)
    assert run.returncode == 0, run.stderr
    assert "pressure p" in run.stdout and "negative" in run.stdout  # f = 0.9 is past the maximum at Gamma = 0.9


def test_out_writes_the_same_json(tmp_path):
    run = granular_bif("homogeneous", "--f", "0.3", "--json", "--out", str(tmp_path / "result"))
    assert run.returncode == 0, run.stderr
    written = json.loads((tmp_path / "result" / "homogeneous.json").read_text())
    printed = json.loads(run.stdout)
    assert written["p"] == printed["p"] and KEYS <= set(written)
    assert [p.name for p in (tmp_path / "result").iterdir()] == ["homogeneous.json"]  # no temporary left


@pytest.mark.parametrize(
    "args, option",
    [(["--f", "1.2"], "--f"), (["--gamma", "0.5"], "--gamma"), (["--R", "-1"], "--R"),
     (["--preset", "nope"], "--preset"), (["--f", "abc"], "--f"), (["--gamma", "0.7", "--gamma1", "0.8"], "--gamma"),
     (["--sigma", "0"], "--sigma"), (["--c", "inf"], "--c"), (["--f", "0"], "--f")],
)
def test_bad_input_exits_2_with_one_line(args, option):
    run = granular_bif("homogeneous", *args)
    assert run.returncode == 2
    assert run.stdout == ""
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1, run.stderr
    assert option in lines[0] and "Traceback" not in run.stderr
    assert "allowed" in lines[0] or "choose from" in lines[0]


def test_unknown_subcommand_and_no_subcommand():
    for args in (["nope"], []):
        run = granular_bif(*args)
        assert run.returncode == 2 and len(run.stderr.strip().splitlines()) == 1


@pytest.mark.mpirun
@pytest.mark.skipif(shutil.which("mpirun") is None, reason="needs mpirun")
def test_under_mpirun_only_rank_0_prints():
    serial = json.loads(granular_bif("homogeneous", "--f", "0.6", "--json").stdout)
    run = granular_bif("homogeneous", "--f", "0.6", "--json", mpi_ranks=2)
    assert run.returncode == 0, run.stderr
    lines = run.stdout.strip().splitlines()
    assert len(lines) == 1
    assert json.loads(lines[0])["p"] == serial["p"]
    diagram = granular_bif("phase-diagram", "--points", "5", "--json", "--quiet", mpi_ranks=2)
    assert diagram.returncode == 0, diagram.stderr
    (line,) = diagram.stdout.strip().splitlines()
    serial_diagram = json.loads(granular_bif("phase-diagram", "--points", "5", "--json", "--quiet").stdout)
    assert json.loads(line)["binodal"]["p"] == serial_diagram["binodal"]["p"]
    bad = granular_bif("homogeneous", "--f", "2", mpi_ranks=2)
    assert bad.returncode == 2
    assert len([line for line in bad.stderr.splitlines() if "granular-bif: error" in line]) == 1


LAUNCHERS = ("OMPI_COMM_WORLD_RANK", "PMI_RANK", "PMIX_RANK")


def test_single_node_mpi_settings_are_defaults_set_for_a_run_outside_a_launcher(monkeypatch):
    import os

    import bifurcation.cli
    from bifurcation import io

    for name in (*io.SINGLE_NODE_MPI, *LAUNCHERS):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.delitem(sys.modules, "mpi4py.MPI", raising=False)  # as in a process MPI has not started in
    monkeypatch.setenv("OMPI_MCA_btl", "self,tcp")  # the user's own choice stays
    monkeypatch.setenv("PMIX_RANK", "0")  # under a launcher ranks may be on other nodes: nothing is set
    assert io.single_node_mpi() == [] and "OMPI_MCA_pml" not in os.environ
    monkeypatch.delenv("PMIX_RANK")
    assert sorted(io.single_node_mpi()) == sorted(set(io.SINGLE_NODE_MPI) - {"OMPI_MCA_btl"})
    assert os.environ["OMPI_MCA_btl"] == "self,tcp" and os.environ["OMPI_MCA_pml"] == "ob1"
    # the command sets them for its run (MPI starts inside it) and removes them afterwards; where
    # MPI is already initialised they would change nothing, and none is set
    for name in io.SINGLE_NODE_MPI:
        monkeypatch.delenv(name, raising=False)
    seen = []
    real = bifurcation.cli.load_commands
    monkeypatch.setattr(bifurcation.cli, "load_commands", lambda: seen.append(os.environ.get("OMPI_MCA_pml")) or real())
    assert bifurcation.cli.main(["homogeneous", "--f", "0.5", "--json"]) == 0
    monkeypatch.setitem(sys.modules, "mpi4py.MPI", object())
    assert bifurcation.cli.main(["homogeneous", "--f", "0.5", "--json"]) == 0
    assert seen == ["ob1", None] and not any(name in os.environ for name in io.SINGLE_NODE_MPI)


@pytest.mark.mpirun
@pytest.mark.skipif(shutil.which("mpirun") is None, reason="needs mpirun")
def test_mpi_starts_with_the_single_node_settings_alone_and_under_mpirun():
    # an Open MPI that rejected one of them would abort in MPI_Init (Open MPI 5 does for osc =
    # pt2pt): a collective across the ranks counts them
    from bifurcation import io

    env = {**{name: value for name, value in run_env().items() if name not in LAUNCHERS}, **io.SINGLE_NODE_MPI}
    code = "from mpi4py import MPI; count = MPI.COMM_WORLD.allreduce(1); MPI.COMM_WORLD.rank or print(count)"
    alone = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert alone.returncode == 0 and alone.stdout.split() == ["1"], alone.stderr
    ranks = launch(["mpirun", "--allow-run-as-root", "--oversubscribe", "-n", "2", sys.executable, "-c", code],
                   env=env, capture_output=True, text=True, timeout=120)
    assert ranks.returncode == 0 and ranks.stdout.split() == ["2"], ranks.stderr


def test_no_convergence_exits_3_with_one_line(monkeypatch, capsys):
    import forms.homogeneous
    from bifurcation.cli import main

    monkeypatch.setattr(forms.homogeneous, "_MAX_ITERATIONS", 1)
    assert main(["homogeneous", "--f", "0.4"]) == 3
    captured = capsys.readouterr()
    assert captured.out == ""
    (line,) = captured.err.strip().splitlines()
    assert "not converged" in line and "f = 0.4" in line


def test_spinodal_and_binodal_json_and_their_absence_above_the_critical_point():
    spin = json.loads(granular_bif("spinodal", "--gamma", "0.9", "--json").stdout)
    assert {"gamma", "f", "p"} <= set(spin) and 0.5 < spin["f"] < 1
    coexist = json.loads(granular_bif("binodal", "--gamma", "0.9", "--json").stdout)
    assert {"gamma", "P", "f_gas", "f_dense"} <= set(coexist)
    assert coexist["f_gas"] < spin["f"] and coexist["f_dense"] == 1.0 and coexist["P"] < spin["p"]
    for command, key in (("spinodal", "f"), ("binodal", "P")):
        for gamma in ("1.2", "1e50"):  # 1e50: the largest Gamma allowed, far above the critical point
            above = granular_bif(command, "--gamma", gamma, "--json")
            assert above.returncode == 0 and json.loads(above.stdout)[key] is None, above.stderr


@pytest.mark.parametrize("args, option", [(["--points", "2"], "--points"), (["--points", "x"], "--points"),
                                          (["--gamma-max", "0.5"], "--gamma-max")])
def test_phase_diagram_bad_input(args, option):
    run = granular_bif("phase-diagram", *args)
    assert run.returncode == 2 and option in run.stderr and len(run.stderr.strip().splitlines()) == 1


def test_single_dash_arguments_go_to_petsc_and_misspelt_options_are_errors(capsys):
    from petsc4py import PETSc

    from bifurcation import cli

    options = cli._PetscOptions(cli.petsc_options(["-bif_cli_test_ksp_type", "gmres", "-bif_cli_test_flag"]))
    database = PETSc.Options()
    assert database.getString("bif_cli_test_ksp_type") == "gmres"
    assert options.unused() == ["bif_cli_test_flag"]  # reading an option marks it used
    assert database.hasName("bif_cli_test_flag") and options.unused() == []
    options.clear()
    assert not database.hasName("bif_cli_test_ksp_type")
    assert cli.main(["homogeneous", "--gama", "0.9"]) == 2
    assert "unrecognized argument: --gama" in capsys.readouterr().err


def _ksp_probe():
    """A command whose solver reads the corrector's options, as the spatial commands' will."""
    from bifurcation.cli import Command, Report

    def run(args):
        from petsc4py import PETSc

        ksp = PETSc.KSP().create(PETSc.COMM_SELF)
        try:
            ksp.setOptionsPrefix("bif_corrector_")
            ksp.setFromOptions()
        finally:
            ksp.destroy()
        return Report("done", {})

    return Command("ksp-probe", "reads -bif_corrector_* options", lambda parser: None, run)


def test_petsc_options_bad_values_and_misspellings(monkeypatch, capsys):
    from bifurcation import cli

    monkeypatch.setattr(cli, "load_commands", lambda: [_ksp_probe()])
    assert cli.main(["ksp-probe", "-bif_corrector_ksp_type", "nonsense"]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "-bif_corrector_ksp_type nonsense" in line and "KSP type" in line and "Traceback" not in line
    assert cli.main(["ksp-probe", "--quiet", "-bif_corrector_ksp_type", "gmres", "-bif_corector_ksp_type", "gmres",
                     "-foo"]) == 0
    captured = capsys.readouterr()
    warned = captured.err.strip().splitlines()
    assert len(warned) == 2 and "-bif_corector_ksp_type" in warned[0] and "-foo" in warned[1]
    assert all("not used" in line for line in warned)  # -bif_corrector_ksp_type was read: no line
    assert captured.out.strip() == "done"


def test_commands_without_a_petsc_solver_refuse_petsc_options():
    for command in ("homogeneous", "spinodal", "binodal", "phase-diagram", "homogeneous-branch"):
        run = granular_bif(command, "-bif_corrector_ksp_type", "gmres")
        assert run.returncode == 2 and run.stdout == ""
        (line,) = run.stderr.strip().splitlines()
        assert "-bif_corrector_ksp_type" in line and "no effect on " + command in line


def test_an_os_error_is_not_blamed_on_out(monkeypatch, capsys):
    import forms.homogeneous
    from bifurcation.cli import main

    def timed_out(*args, **kwargs):  # FFCx's message, for a cache file that is gone by now
        raise TimeoutError("JIT compilation timed out, probably due to a failed previous compile.\n"
                           "        Try cleaning cache (e.g. remove /nonexistent/libffcx_forms_x.c) or increase timeout parameter.")

    monkeypatch.setattr(forms.homogeneous, "homogeneous_state", timed_out)
    assert main(["homogeneous"]) == 1
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "--out" not in line and "JIT compilation timed out" in line

    def missing(*args, **kwargs):
        raise FileNotFoundError(2, "No such file or directory", "/nonexistent/table.dat")

    monkeypatch.setattr(forms.homogeneous, "homogeneous_state", missing)
    assert main(["homogeneous"]) == 1
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "--out" not in line and "/nonexistent/table.dat" in line


def test_module_entry_point_from_a_source_tree_without_installation():
    # Debian's interpreter, no venv, no PYTHONPATH: only the checkout in the working directory.
    env = {key: value for key, value in run_env().items() if key not in ("PYTHONPATH", "VIRTUAL_ENV")}
    run = subprocess.run(["/usr/bin/python3", "-m", "bifurcation", "--help"], cwd=Path(__file__).resolve().parents[1],
                         capture_output=True, text=True, env=env, timeout=60)
    assert run.returncode == 0, run.stderr
    listed = {line.split()[0] for line in run.stdout.splitlines() if line.startswith("    ")}
    assert {"homogeneous", "spinodal", "binodal", "phase-diagram", "homogeneous-branch"} <= listed


def test_installed_entry_points_list_the_same_commands(monkeypatch):
    from bifurcation import cli

    from_tree = [command.name for command in cli.load_commands()]
    monkeypatch.setattr(cli, "_source_tree_targets", lambda: [])  # as in an installation elsewhere
    assert [command.name for command in cli.load_commands()] == from_tree


def test_help_shows_the_presets_defaults_and_what_out_writes():
    binodal = granular_bif("binodal", "--help").stdout
    assert "fig1 0.4335, fig2 0.9736, fig3 0.9736" in " ".join(binodal.split())  # --bbar
    assert "also write binodal.json to DIR" in " ".join(binodal.split())
    diagram = " ".join(granular_bif("phase-diagram", "--help").stdout.split())
    assert "phase-diagram.json, phase-diagram.png, phase-diagram.pdf" in diagram
    assert "--gamma X" not in diagram and "--gamma1 X" in diagram


def test_phase_diagram_takes_no_gamma_and_needs_no_valid_one():
    run = granular_bif("phase-diagram", "--gamma", "0.9")
    assert run.returncode == 2 and "--gamma" in run.stderr
    # --gamma1 above the preset's Gamma (0.9) is fine: the diagram spans Gamma itself.
    run = granular_bif("phase-diagram", "--gamma1", "1.0", "--points", "3", "--json")
    assert run.returncode == 0, run.stderr
    assert "gamma" not in json.loads(run.stdout)["params"]


def test_a_preset_value_is_named_as_the_presets():
    run = granular_bif("homogeneous", "--gamma1", "1.0")
    assert run.returncode == 2
    (line,) = run.stderr.strip().splitlines()
    assert "--gamma1 1.0" in line and "preset fig3" in line and "--gamma too" in line


def test_inputs_are_printed_with_all_their_digits():
    run = granular_bif("homogeneous", "--f", "0.9999999999")
    assert "at f = 0.9999999999," in run.stdout
    run = granular_bif("spinodal", "--gamma", "0.9000000001")
    assert "Gamma = 0.9000000001 " in run.stdout


@pytest.mark.parametrize("args, status, words", [
    (["homogeneous", "--bbar", "1e300"], 2, "--bbar"),
    (["homogeneous", "--mu0", "0.1"], 2, "--gradient-flux"),
    (["homogeneous", "--f", "1e-300"], 2, "--f 1e-300"),  # beyond double precision
    (["homogeneous", "--f", "1e-101"], 2, "1e-100 <= f"),
    (["homogeneous", "--gamma", "1e99"], 2, "--gamma"),
    (["binodal", "--gamma", "1e99"], 2, "--gamma"),
    (["homogeneous", "--f", "1e-100", "--bbar", "1e90"], 2, "beyond double precision"),  # each in range
    (["homogeneous-branch", "--step", "1e-9"], 2, "--step"),
])
def test_extreme_inputs_end_in_one_line(args, status, words):
    run = granular_bif(*args)
    assert run.returncode == status
    (line,) = run.stderr.strip().splitlines()
    assert words in line and "Traceback" not in run.stderr


def test_unwritable_out_is_an_input_error(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    run = granular_bif("homogeneous", "--out", str(blocker))
    assert run.returncode == 2
    (line,) = run.stderr.strip().splitlines()
    assert "--out" in line and "Traceback" not in run.stderr


def test_phase_diagram_without_any_coexistence():
    # delta0 = 0.2 < Gamma_1^2: delta < 1 at every Gamma > Gamma_1, p_hom rises to close packing.
    run = granular_bif("phase-diagram", "--delta0", "0.2", "--points", "5", "--json")
    assert run.returncode == 0, run.stderr
    data = json.loads(run.stdout)
    assert data["critical"] is None and data["f_c"] is None and data["binodal"]["gamma"] == []


def test_the_0d_commands_do_not_load_mpi_petsc_or_dolfinx():
    # Importing mpi4py.MPI alone took half of a 0.5 s `binodal` process; outside mpirun a process is rank 0.
    env = {key: value for key, value in run_env().items()
           if key not in ("OMPI_COMM_WORLD_RANK", "PMI_RANK", "PMIX_RANK")}
    code = ("import sys; from bifurcation.cli import main; status = main(['binodal', '--gamma', '0.9', '--json']); "
            "print(sorted(m for m in ('mpi4py', 'petsc4py', 'dolfinx', 'matplotlib') if m in sys.modules), status)")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60)
    assert run.stdout.strip().splitlines()[-1] == "[] 0", run.stderr


def test_switch_at_takes_all_or_indices():
    from bifurcation.cli import build_parser, load_commands

    parser = build_parser(load_commands())
    parse = lambda text: parser.parse_args(["branches", "--switch-at", text]).switch_at
    assert parse("all") == "all" and parse("2,0,2") == [0, 2] and parse("3") == [3]
    assert parser.parse_args(["branches"]).switch_at is None  # the default is decided once the branch points are known


@pytest.mark.parametrize("value", ["-1", "x", "1,-1", "0,,2", ""])
def test_switch_at_refuses_what_is_not_an_index(value):
    run = granular_bif("branches", "--switch-at", value, "--no-switch")
    assert run.returncode == 2 and run.stdout == ""
    (line,) = run.stderr.strip().splitlines()
    assert "--switch-at" in line and "Traceback" not in run.stderr


def test_switch_at_beyond_the_branch_points_is_skipped_and_the_rest_is_written(tmp_path):
    # 1D, L = 50, f up to 0.84: the dispersion relation puts the modes cos(i pi x/L), i = 1, 2, 3
    # there, so 5 does not exist and 0 does
    run = granular_bif("branches", "--dim", "1", "--length", "50", "--cells", "200", "--f-start", "0.8", "--f-stop", "0.84",
                       "--switch-stop", "0.88", "--switch-at", "0,5", "--json", "--quiet", "--out", str(tmp_path / "out"))
    assert run.returncode == 0, run.stderr
    (warning,) = [line for line in run.stderr.splitlines() if "--switch-at" in line]
    assert "5" in warning and "skipped" in warning
    data = json.loads((tmp_path / "out" / "branches.json").read_text())
    assert data == json.loads(run.stdout)
    points = [b for b in data["bifurcations"] if b["kind"] != "fold"]
    assert len(points) == 3 and len(data["homogeneous"]["f"]) > 3
    assert [(b["from_branch_point"], b["sign"]) for b in data["branches"]] == [(0, 1), (0, -1)]
    assert all(b["error"] is None and len(b["f"]) > 3 for b in data["branches"])


# the first zeros of J_m' (Abramowitz & Stegun 9.5), m = 1, 2, 0: the disk's first Neumann modes
DISK_MODES = {"m = 1": 1.8411838, "m = 2": 3.0542369, "m = 0": 3.8317060}


def _disk(*args):
    run = granular_bif("branches", "--dim", "2", "--domain", "disk", "--length", "16", "--f-start", "0.8", *args,
                       "--json", "--quiet")
    assert run.returncode == 0, run.stderr
    data = json.loads(run.stdout)
    points = [b for b in data["bifurcations"] if b["kind"] != "fold"]
    radius = 8.0
    # which Bessel zero each branch point's computed k is (P1 at cell size 0.5: within 0.5%)
    named = [next(name for name, zero in DISK_MODES.items() if abs(b["k"] * radius / zero - 1) < 5e-3) for b in points]
    return run, data, points, named


def test_disk_switches_by_default_at_its_first_axisymmetric_branch_point():
    _, data, points, named = _disk("--f-stop", "0.915", "--switch-stop", "0.94")
    # m = 1 and m = 2 (double, rotations) turn unstable before m = 0
    assert named == ["m = 1", "m = 2", "m = 0"] and [b["multiplicity"] for b in points] == [2, 2, 1]
    assert {b["from_branch_point"] for b in data["branches"]} == {2} and len(data["branches"]) == 2
    # both to the bound: the ring's half passes f = 0.931, where a double pair of eigenvalues crosses
    # zero and the bordered matrix at one of the location's points is singular (its failed
    # factorisation once failed every later one, and the branch stopped there)
    assert all(b["error"] is None and b["stop_reason"] == "parameter bound" and b["f"][-1] == 0.94
               for b in data["branches"])


def test_disk_refuses_a_non_axisymmetric_branch_point_and_keeps_the_homogeneous_results():
    run, data, points, named = _disk("--f-stop", "0.85", "--switch-at", "0")
    assert named == ["m = 1"] and len(data["homogeneous"]["f"]) > 3
    (record,) = data["branches"]
    assert record["from_branch_point"] == 0 and "f" not in record
    assert "--domain half-disk" in record["error"]
    assert any("no switching at branch point 0" in line for line in run.stderr.splitlines())
