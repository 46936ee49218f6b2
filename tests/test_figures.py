"""The figures show computed data only, follow the convention of bifurcation diagrams (stable
solid, unstable dashed, stability taken from the data) and say what they show."""
import numpy as np
import pytest

from bifurcation import io
from forms.parameters import preset

pytest.importorskip("matplotlib")


def _lines(axes):
    return [line for line in axes.get_lines() if len(line.get_xdata())]


def _diagram(**changes):
    from forms.phase_diagram import phase_diagram
    from forms.plots.phase_diagram import figure

    gamma_max = changes.pop("gamma_max", None)
    data = io.to_jsonable(phase_diagram(preset("fig3", **changes), gamma_max=gamma_max, points=6).as_dict())
    return data, figure(data)


def test_phase_diagram_draws_nothing_beyond_the_computed_gamma():
    data, fig = _diagram(gamma_max=0.9)
    axes = fig.axes[0]
    critical = data["critical"]["gamma"]
    for line in _lines(axes):
        gamma = np.asarray(line.get_ydata(), dtype=float)
        if np.any(gamma > 0.9):  # only the critical point's own marker lies above --gamma-max
            assert gamma.tolist() == [critical] and line.get_linestyle() == "None"


def test_phase_diagram_legend_lists_each_curve_once_and_an_inset_resolves_close_packing():
    _, fig = _diagram(R=0.0)
    labels = [text.get_text() for text in fig.axes[0].get_legend().get_texts()]
    assert sum("R = 0" in label.replace("$", "") for label in labels) == 1, labels
    _, fig = _diagram()
    (inset,) = fig.axes[0].child_axes
    assert inset.get_xscale() == "log"
    curves = [line for line in _lines(inset) if len(line.get_xdata()) > 2]  # not the line at Gamma_c
    smallest = min(np.min(line.get_xdata()) for line in curves)
    assert smallest < 1e-6  # the curves' approach to f = 1, which the main axes cannot show


def _branch_data(f, p):
    return {"param": "f", "preset": "fig2", "params": {"gamma": 0.9},
            "points": [{"f": a, "gamma": 0.9, "p": b} for a, b in zip(f, p)],
            "special": [{"kind": "spinodal", "f": 0.5, "gamma": 0.9, "p": 0.25}]}


def _solid_and_dashed(axes):
    pieces = {"-": [], "--": []}
    for line in _lines(axes):
        if line.get_linestyle() in pieces:
            pieces[line.get_linestyle()].append(np.asarray(line.get_xdata(), dtype=float))
    return pieces


def test_homogeneous_branch_plot_dashes_the_unstable_stretch_and_has_a_title():
    from forms.plots.homogeneous_branch import figure

    f = np.linspace(0.1, 0.9, 17)
    fig = figure(_branch_data(f, f * (1 - f)))  # maximum at f = 0.5: unstable beyond
    axes = fig.axes[0]
    pieces = _solid_and_dashed(axes)
    assert pieces["-"] and pieces["--"]
    assert max(x.max() for x in pieces["-"]) <= 0.5 <= min(x.min() for x in pieces["--"])
    assert "fig2" in axes.get_title() and "0.9" in axes.get_title()


def test_fig2_dashes_the_unstable_stretch_and_labels_the_minimum_slope():
    from studies import fig2

    f = np.linspace(0.01, 0.99, 50)
    data = {"f": f, "p": f * (1 - f), "dp_df": 1 - 2 * f, "gamma": 0.9, "p_max": {"f": 0.5, "p": 0.25},
            "negative_compressibility": [{"f_start": 0.5, "f_stop": 0.99}]}
    fig = fig2.plot(data)
    top = fig.axes[0]
    pieces = _solid_and_dashed(top)
    assert max(x.max() for x in pieces["-"]) <= 0.51 and min(x.min() for x in pieces["--"]) >= 0.49
    texts = [text.get_text() for axes in fig.axes for text in axes.texts]
    assert not any(r"\min dp" in text for text in texts) and any("minimum of" in text for text in texts)
