"""forms.branches as a library: its settings, its figures' marks and legends, its field files."""
import re

import numpy as np
import pytest

from bifurcation.errors import InputError
from forms.branches import (BranchesResult, BranchesSettings, HomogeneousBranchPoint, HomogeneousPoint,
                            SwitchedBranchResult, SwitchedFold, to_json)
from forms.parameters import preset


@pytest.mark.parametrize("changes, option", [({"f_start": 1.2}, "--f-start"), ({"f_stop": 0.0}, "--f-stop"),
                                             ({"step": 0.5}, "--step"), ({"nev": 0}, "--nev"),
                                             ({"switch_low": 0.98}, "--switch-low"),
                                             ({"switch_at": (0, -1)}, "--switch-at"),
                                             ({"f_start": 0.6, "f_stop": 0.6}, "--f-start")])
def test_settings_name_the_option_and_its_range(changes, option):
    with pytest.raises(InputError, match=re.escape(option)):
        BranchesSettings(**changes)


def test_settings_keep_switch_points_sorted_once():
    assert BranchesSettings(switch_at=[2, 0, 2]).switch_at == (0, 2)
    assert BranchesSettings(switch_at="all").switch_at == "all"


def _domain():
    from forms.spatial import Domain

    return Domain(1, "interval", 50.0, None, 200, 1)


def _switched(sign, f, p, at=0):
    n = len(f)
    record = {"f": list(f), "p": list(p), "eps_min": [0.1] * n, "f_gas": [0.6] * n, "n_unstable": [1] * 3 + [0] * (n - 3),
              "from_branch_point": at, "direction": 0, "sign": sign, "folds": [], "stability_changes": []}
    x = np.linspace(0, 50, 11)[:, None]
    return SwitchedBranchResult(record, [(f[-1], x, np.exp(-x[:, 0]) + 1e-3)])


def _result(pair=True):
    """A synthetic run: two homogeneous branch points, two switched halves from the first (mirror
    images when `pair`), a fold on each."""
    f = np.linspace(0.78, 0.9, 13)
    homogeneous = [HomogeneousPoint(x, 2.8 - (x - 0.81) ** 2, int(x > 0.81) + int(x > 0.82), (-0.1, 0.1), 3,
                                    {"count": "inertia"}, {"eps_min": 1 / x - 1, "eps_max": 1 / x - 1}) for x in f]
    x = np.linspace(0, 50, 11)[:, None]
    points = [HomogeneousBranchPoint(i, fb, 2.78, 0.9, "pitchfork", k, [k], 1, 1e-13, 1e-7, i, i + 1, [0.0], 0.2,
                                     f"cos({i + 1} pi x/L)", k, 1, fb, [(x, np.cos(k * x[:, 0]))])
              for i, (fb, k) in enumerate([(0.813, 0.0628), (0.822, 0.1257)])]
    fs = np.linspace(0.813, 0.7, 10)
    ps = 2.78 - 3 * (fs - 0.813) ** 2
    other = ps if pair else ps - 0.05
    switched = [_switched(1, fs, ps), _switched(-1, fs, other)]
    folds = [SwitchedFold(0.7, ps[-1], 0), SwitchedFold(0.7, other[-1], 1)]
    return BranchesResult(preset("fig3"), _domain(), BranchesSettings(), homogeneous, points, folds, switched,
                          "parameter bound", {}, {"total_s": 1.0}, {}, {"P": 2.4, "f_gas": 0.66}, 202, 1)


def _legend(axes):
    legend = axes.get_legend() or next(a.get_legend() for a in axes.figure.axes if a.get_legend())
    return [text.get_text() for text in legend.get_texts()]


def test_json_keeps_the_interface_keys_and_puts_folds_after_the_branch_points():
    data = to_json(_result(), "fig3")
    assert set(data["homogeneous"]) >= {"f", "p", "n_unstable"}
    assert [b["kind"] for b in data["bifurcations"]] == ["pitchfork", "pitchfork", "fold", "fold"]
    assert all({"f", "p", "kind", "k", "multiplicity"} <= set(b) for b in data["bifurcations"])
    assert [b["branch"] for b in data["bifurcations"][2:]] == [0, 1]
    assert all({"f", "p", "eps_min", "f_gas", "n_unstable"} <= set(b) for b in data["branches"])


def test_mirror_halves_are_drawn_once_and_labelled_as_a_pair():
    pytest.importorskip("matplotlib")
    from forms.plots.branches import branch_diagram, mirror_groups

    assert mirror_groups(_result(pair=True)) == [[0, 1]]
    assert mirror_groups(_result(pair=False)) == [[0], [1]]
    figure = branch_diagram(_result(pair=True))
    axes = figure.axes[0]
    labels = _legend(axes)
    assert sum("mirror images" in label for label in labels if "fold" not in label) == 2  # stable, unstable
    assert not any(label.startswith("branch 1") for label in labels)
    # every legend entry is a line with data on the diagram
    drawn = {line.get_label() for line in axes.get_lines() if np.isfinite(np.asarray(line.get_ydata(), float)).any()}
    assert set(labels) <= drawn
    (fold,) = [line for line in axes.get_lines() if line.get_label().startswith("fold")]
    assert fold.get_xdata().tolist() == [0.7]  # on its branch, with its branch's colour
    branch = next(line for line in axes.get_lines() if "mirror images" in line.get_label())
    assert fold.get_color() == branch.get_color()


def test_spectrum_and_modes_mark_only_the_homogeneous_branch_points():
    pytest.importorskip("matplotlib")
    from forms.plots.branches import eigenvalues, modes

    result = _result()
    axes = eigenvalues(result).axes[0]
    vertical = [line.get_xdata()[0] for line in axes.get_lines() if len(set(line.get_xdata())) == 1
                and line.get_linestyle() == ":"]
    assert vertical == [0.813, 0.822]  # not the folds at f = 0.7
    titles = [a.get_title() for a in modes(result).axes]
    assert titles[0].startswith("0: f = 0.813000") and titles[1].startswith("1: f = 0.822000")


def test_profiles_show_the_local_filling_fraction_beside_zeta_minus_one():
    pytest.importorskip("matplotlib")
    from forms.plots.branches import profiles

    figure = profiles(_result())
    left, right = figure.axes[:2]
    assert left.get_yscale() == "log" and "1/\\zeta" in right.get_ylabel()
    (curve,) = [line for line in right.get_lines() if len(line.get_xdata()) == 11]
    eps = np.exp(-np.linspace(0, 50, 11)) + 1e-3
    assert np.allclose(curve.get_ydata(), 1 / (1 + eps))
    assert len(figure.axes) == 2  # the mirror half is not drawn again


def test_field_series_time_is_what_it_says_and_must_increase(tmp_path):
    from mpi4py import MPI

    from bifurcation import _compat
    from bifurcation.fields import FieldSeries

    mesh = _compat.interval_mesh(MPI.COMM_WORLD, 4, 1.0)
    x = __import__("ufl").SpatialCoordinate(mesh)
    series = FieldSeries(tmp_path / "s.xdmf", mesh, {"zeta": 1 + x[0]}, time="f", constants=("f",))
    for f in (0.8, 0.85):
        series.write(f, {"f": f})
    with pytest.raises(ValueError, match="increase"):
        series.write(0.85, {"f": 0.85})
    series.close()
    text = (tmp_path / "s.xdmf").read_text() if MPI.COMM_WORLD.rank == 0 else ""
    if MPI.COMM_WORLD.rank == 0:
        assert '<Information Name="time" Value="f"' in text
        assert [float(t) for t in re.findall(r'Time Value="([^"]+)"', text)] == [0.8, 0.85] * 2  # the zeta series, the f series
        assert text.count('Attribute Name="f"') == 2
