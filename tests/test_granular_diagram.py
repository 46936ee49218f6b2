"""The 1D box's diagram (forms/diagram.py, `granular-bif diagram`): the n-front branches built by
reflection carry n fronts and the Morse index n - 1 of an n-layer state under a mass constraint
(as for Cahn-Hilliard), above the resolution floor; deflation finds the same states at f = 0.8;
the command writes, refuses, resumes, and gives the same diagram under MPI."""
import json
import math

import numpy as np
import pytest

from test_checkpoint import _kill_when, _run

pytestmark = pytest.mark.xdist_group("granular_diagram")

F = 0.8


def _diagram(length: float, fronts: int, keep_states: bool = False, comm=None):
    from forms.diagram import DiagramSettings, default_cells, diagram
    from forms.parameters import preset
    from forms.spatial import Domain

    domain = Domain(1, "interval", length, None, default_cells(length, fronts), 1)
    return diagram(preset("fig3"), domain, DiagramSettings(fronts=fronts), keep_states=keep_states, comm=comm)


@pytest.fixture(scope="module")
def box100():
    """L = 100, Gamma = 0.9, n = 1 to 4, states kept for deflation."""
    result = _diagram(100.0, 4, keep_states=True)
    yield result
    result.destroy()


def _followed(data: dict) -> list[dict]:
    return [b for b in data["branches"] if b["mirror_of"] is None and b["kind"] == "fronts"]


def _crossings(f: list[float], value: float) -> list[int]:
    return [i for i in range(len(f) - 1) if (f[i] - value) * (f[i + 1] - value) <= 0]


def test_the_box_has_the_branch_points_of_the_dispersion_relation_and_a_pair_of_halves_at_each(box100):
    data = box100.as_record()
    (root,) = [b for b in data["branches"] if b["kind"] == "homogeneous"]
    modes = [bp["mode"] for bp in root["branch_points"]]
    assert modes[:4] == [1, 2, 3, 4]
    for bp in root["branch_points"]:
        # P1 at 4 cells per diameter: the discrete eigenvalue's k^2 is off by (k h)^2/12
        assert abs(bp["f"] - bp["f_analytic"]) < 1e-5
        assert (bp["n_unstable_before"], bp["n_unstable_after"]) == (bp["mode"] - 1, bp["mode"])
    for n in (1, 2, 3, 4):
        halves = [b for b in data["branches"] if b["fronts"] == n]
        assert sorted(b["sign"] for b in halves) == [-1, 1]
        assert all(b["parent"] == 0 and b["branch_point"] == modes.index(n) for b in halves)
        mirrors = [b for b in halves if b["mirror_of"] is not None]
        assert len(mirrors) == (1 if n % 2 else 0)  # odd n: the halves are images under x -> L - x
        for b in halves:
            # the sub-box's first branch point is the box's n-th: the same discrete eigenvalue
            assert abs(b["sub_box"]["branch_point_difference"]) < 1e-8


def test_each_n_front_branch_has_n_fronts_one_fold_and_reaches_f_stop_without_wandering(box100):
    for b in _followed(box100.as_record()):
        p = b["points"]
        assert set(p["fronts"]) == {b["fronts"]}
        assert len(b["folds"]) == 1 and b["error"] is None and b["stop_reason"] == "parameter bound"
        assert max(p["f"]) == pytest.approx(0.97, abs=1e-12)
        # f falls to the fold and rises from it to f_stop: no wandering back and forth
        fold = int(np.argmin(p["f"]))
        assert np.all(np.diff(p["f"][:fold + 1]) < 0) and np.all(np.diff(p["f"][fold:]) > 0)

def _check_morse_index(data: dict) -> int:
    """n - 1 unstable eigenvalues at every n-front state past the sub-box's fold (the clusters with
    their plateaus), n before it (the critical nuclei between the branch point and the fold: the
    sub-box's own unstable mode besides), wherever no eigenvalue is within the floor; where one is,
    the state is marginal and has fewer, and an n-front state is never reported stable. Returns the
    number of points checked above the floor."""
    checked = 0
    for b in _followed(data):
        n, p = b["fronts"], b["points"]
        (fold,) = [c["after_point"] for c in b["branch_points"] if c["kind"] == "fold"]
        for i, (count, marginal, floor) in enumerate(zip(p["n_unstable"], p["marginal"], p["floor"])):
            expected = n - 1 if i > fold else n
            assert floor > 0
            if count == 0 and n >= 2:
                assert marginal
            if marginal:
                assert count < expected
                continue
            assert count == expected, (n, b["sign"], p["f"][i], p["eigenvalues"][i], floor)
            # the smallest of the unstable ones lies above the floor, the next one below zero
            values = sorted(p["eigenvalues"][i], reverse=True)
            if expected:
                assert values[expected - 1] > floor
            if expected < len(values):
                assert values[expected] < 0
            checked += 1
    return checked



def test_every_n_front_state_has_n_minus_1_unstable_eigenvalues_above_the_floor(box100):
    assert _check_morse_index(box100.as_record()) > 300


def test_clusters_at_both_walls_fall_below_the_floor_and_are_reported_marginal(box100):
    # their mass exchange goes through the dense cores, whose eps falls to round-off as f grows
    (walls,) = [b for b in _followed(box100.as_record()) if b["fronts"] == 2 and b["sign"] == -1]
    p = walls["points"]
    high = [i for i, f in enumerate(p["f"]) if f > 0.9]
    assert high and all(p["marginal"][i] and p["n_unstable"][i] == 0 for i in high)
    assert any(c["kind"] == "floor" for c in walls["branch_points"])


def test_the_one_front_state_is_the_only_stable_inhomogeneous_state_at_f_08(box100):
    from forms.parameters import preset
    from forms.spatial import finite_size_spinodal

    data = box100.as_record()
    stable = []
    for b in data["branches"]:
        p = b["points"]
        if not p:
            continue
        for i in _crossings(p["f"], F):
            counts = {p["n_unstable"][i], p["n_unstable"][i + 1]}
            assert len(counts) == 1  # no count changes between the two points around f = 0.8
            if counts == {0}:
                assert not p["marginal"][i] and not p["marginal"][i + 1]
                stable.append(b["fronts"])
    # the homogeneous gas at 0.8 lies below the box's first branch point (dispersion relation): it is
    # linearly stable there (metastable); among the phase-separated states only the one-front one is
    assert F < finite_size_spinodal(preset("fig3"), math.pi / 100.0)
    assert sorted(stable) == [0, 1]


def _mirror_and_distance(model):
    from bifurcation.diagram import dof_symmetry
    from bifurcation.newton import LinearSystem

    system = LinearSystem(model.problem, "f")
    mirror = dof_symmetry(model.problem, lambda x: np.column_stack([model.domain.length - x[:, 0], x[:, 1:]]))

    def distance(a, b):
        offset = a.copy().axpy(-1.0, b)
        try:
            return system.norm(offset) / (1.0 + system.norm(a))
        finally:
            offset.destroy()

    return system, mirror, distance


# Power 1 and shift 10: with defcon's 2 and 1, 8 of the 17 seeds diverged, with power 1 and
# shift 1 two (both next to a deflated near-homogeneous state); none with these. The step
# tolerance 1e-6: at the two-front states of L = 100 the coarsening eigenvalue is 1e-9 to 1e-10,
# and the fixed-f Newton step keeps round-off amplified along that mode (1e-7 to 1e-8) while the
# scaled residual, which certifies the root, is at its 1e-10 tolerance.
def _search():
    from bifurcation.deflation import DeflationSettings

    return DeflationSettings(power=1.0, shift=10.0, tolerance=1e-6, distinct=1e-5, max_searches=2)


def test_deflation_at_f_08_finds_the_diagrams_states_and_no_other(box100):
    """Deflated Newton (bifurcation.deflation) at f = 0.8 from the diagram's states at f = 0.79,
    every solution found deflated before the next search: the set it finds is the set of the
    diagram's states at 0.8, each matched up to the mirror x -> L - x; a second search from every
    seed, with its own solution deflated too, looks for states the diagram lacks."""
    from bifurcation.deflation import deflated_continuation
    from forms.diagram import states_at

    known = states_at(box100, F)
    seeds = states_at(box100, 0.79)
    # homogeneous, and every n-front branch crosses 0.8 twice (before and after its fold)
    assert len(known) == 1 + 2 * sum(1 for b in box100.branches if b.kind == "fronts")
    system, mirror, distance = _mirror_and_distance(box100.model)
    found = deflated_continuation(box100.model.problem, "f", [F], [state for _, state in seeds],
                                  _search())
    solutions = [branch.states[0] for branch in found]
    unmatched = []
    matched = set()
    for solution in solutions:
        image = mirror(solution)
        near = [i for i, (_, state) in enumerate(known) if min(distance(state, solution), distance(state, image)) < 1e-5]
        image.destroy()
        if near:
            matched.update(near)
        else:
            unmatched.append(solution)
    print(f"deflation: {len(solutions)} solutions, {len(matched)} of the diagram's {len(known)} states matched, "
          f"{len(unmatched)} not in the diagram")
    assert not unmatched, "deflation found states the diagram lacks"
    assert matched == set(range(len(known)))
    for branch in found:
        branch.destroy()
    for _, state in known + seeds:
        state.destroy()
    system.destroy()


# -- the command ------------------------------------------------------------------------------

SMALL = ["diagram", "--length", "50", "--fronts", "3", "--quiet"]


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """`granular-bif diagram` at L = 50, n = 1 to 3: its folder and JSON."""
    folder = tmp_path_factory.mktemp("diagram") / "whole"
    _run(*SMALL, "--out", str(folder))
    return folder, json.loads((folder / "diagram.json").read_text())


def test_the_command_writes_the_tree_streams_fields_and_plot(small):
    folder, data = small
    assert (folder / "diagram.png").stat().st_size > 10_000
    for b in data["branches"]:
        if b["mirror_of"] is not None:
            assert b["stream"] is None
            continue
        lines = [json.loads(line) for line in (folder / b["stream"]).read_text().splitlines()]
        points = [line for line in lines if line["type"] == "point"]
        assert len(points) == len(b["points"]["f"])
        assert (folder / b["fields"]).exists()
        for key in ("n_unstable", "marginal", "floor", "fronts"):
            assert len(b["points"][key]) == len(b["points"]["f"])
    assert [b["fronts"] for b in data["branches"]] == [0, 1, 1, 2, 2, 3, 3]


def test_the_morse_index_holds_at_l_50_where_the_eigenvalues_are_larger(small):
    _, data = small
    assert _check_morse_index(data) > 200
    # at L = 50 the two-front states' coarsening eigenvalue stays above the floor up to f = 0.97
    for b in _followed(data):
        if b["fronts"] == 2:
            assert not any(b["points"]["marginal"])


@pytest.mark.parametrize("args, words", [(["--depth", "3"], "--depth 3 is outside the allowed range"),
                                         (["--cells", "201"], "--cells 201 is not allowed with --fronts 3"),
                                         (["--f-stop", "1.5"], "--f-stop 1.5 is outside the allowed range"),
                                         (["--f-start", "0.9"], "must lie below the box's first branch point")])
def test_bad_input_exits_2_with_one_line_naming_the_option(args, words):
    done = _run(*SMALL, *args, check=False)
    assert done.returncode == 2 and words in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1


def _records(folder) -> int:
    manifest = folder / "checkpoint" / "checkpoint.json"
    try:
        return len(json.loads(manifest.read_text())["records"])
    except (OSError, ValueError, KeyError):
        return 0


def _comparable(data: dict) -> list[dict]:
    drop = {"seconds", "stream", "fields"}
    branches = [{k: v for k, v in b.items() if k not in drop} for b in data["branches"]]
    for b in branches:
        if b["sub_box"]:
            b["sub_box"] = {k: v for k, v in b["sub_box"].items() if k != "seconds"}
    return branches


def test_a_killed_diagram_resumes_branch_by_branch_to_the_uninterrupted_result(small, tmp_path):
    _, expected = small
    killed = tmp_path / "killed"
    # killed once the homogeneous branch and the one-front pair are saved, in the two-front pair
    _kill_when([*SMALL, "--out", str(killed)], lambda: _records(killed) >= 3)
    assert not (killed / "diagram.json").exists()
    _run(*SMALL, "--resume", str(killed))
    resumed = json.loads((killed / "diagram.json").read_text())
    assert resumed["timing"]["restored"] >= 3
    assert _close(_comparable(resumed), _comparable(expected))


def _close(a, b) -> bool:
    """Equal structure, numbers to 1e-9 relative (the branches recomputed after the kill)."""
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        return all(_close(a[k], b[k]) for k in a)
    if isinstance(a, list):
        assert len(a) == len(b)
        return all(_close(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float):
        assert a == pytest.approx(b, rel=1e-9, abs=1e-13)
        return True
    assert a == b
    return True


@pytest.mark.mpi
def test_the_diagram_is_the_same_on_one_rank_and_on_all(several_ranks):
    """On every rank the diagram computed alone (COMM_SELF) and together (COMM_WORLD): under
    mpirun -n 2 the serial and the parallel diagram."""
    from mpi4py import MPI

    alone = _diagram(50.0, 2, comm=MPI.COMM_SELF).as_record()
    together = _diagram(50.0, 2, comm=MPI.COMM_WORLD).as_record()
    assert together["ranks"] == MPI.COMM_WORLD.size
    assert [b["fronts"] for b in alone["branches"]] == [b["fronts"] for b in together["branches"]]
    for one, all_ in zip(alone["branches"], together["branches"]):
        assert one["mirror_of"] == all_["mirror_of"]
        if not one["points"]:
            continue
        a, b = one["points"], all_["points"]
        assert len(a["f"]) == len(b["f"])
        assert np.allclose(a["f"], b["f"], rtol=0, atol=1e-9) and np.allclose(a["p"], b["p"], rtol=1e-8)
        assert a["fronts"] == b["fronts"]
        for i in range(len(a["f"])):
            if not (a["marginal"][i] or b["marginal"][i]):
                assert a["n_unstable"][i] == b["n_unstable"][i]
        assert [bp.get("kind") for bp in one["branch_points"]] == [bp.get("kind") for bp in all_["branch_points"]]
    ok = MPI.COMM_WORLD.allreduce(1, op=MPI.SUM)
    assert ok == MPI.COMM_WORLD.size
