import math

import pytest

from forms.parameters import PRESETS, ModelParameters, ParameterError, bbar_from_experiment, preset
from forms.parameters import EXPERIMENTS


@pytest.mark.parametrize("name", ["fig2", "fig3"])
def test_preset_bbar_matches_its_experiment(name):
    nu, d, alpha = EXPERIMENTS[name]
    assert PRESETS[name].alpha == alpha
    assert bbar_from_experiment(nu, d, alpha) == pytest.approx(PRESETS[name].bbar, rel=2e-4)


def test_fig1_bbar_is_the_papers_printed_value():
    # The paper prints 0.4335 for 40 Hz, 1 mm, alpha = 0.9; the formula gives 0.4327.
    # The preset keeps the printed value; the 0.2% gap is recorded here.
    nu, d, alpha = EXPERIMENTS["fig1"]
    assert bbar_from_experiment(nu, d, alpha) == pytest.approx(PRESETS["fig1"].bbar, rel=3e-3)


@pytest.mark.parametrize(
    "name, value",
    [("gamma", 0.6), ("gamma", 0.3), ("gamma1", -0.1), ("bbar", 0.0), ("delta0", -1.0), ("R", -1e-9),
     ("alpha", 1.0), ("alpha", 0.0), ("c", 0.0), ("a1", -1.0), ("sigma", 0.0), ("mu0", -0.5),
     ("gamma", math.nan), ("bbar", math.inf)],
)
def test_invalid_parameter_is_named_with_its_range(name, value):
    with pytest.raises(ParameterError) as raised:
        ModelParameters(**{name: value})
    assert raised.value.name == name
    assert name in str(raised.value) and repr(value) in str(raised.value)


def test_gamma_range_quotes_the_threshold_in_force():
    with pytest.raises(ParameterError, match=r"gamma1 = 0.7 < gamma"):
        preset("fig2", gamma1=0.7, gamma=0.65)


def test_unknown_preset():
    with pytest.raises(ParameterError, match="fig1, fig2, fig3"):
        preset("nope")


def test_gradient_flux_prefactor():
    assert preset("fig3").gradient_flux_coefficient == 0.0  # off unless asked for
    assert preset("fig3", R=0.0, gradient_flux=True).gradient_flux_coefficient == 0.0  # elastic: no such flux
    inelastic = preset("fig3", gradient_flux=True).gradient_flux_coefficient
    assert 0 < inelastic < 0.5
    assert preset("fig3", gradient_flux=True, mu0=0.2).gradient_flux_coefficient == 0.2


def test_parameters_are_frozen():
    with pytest.raises(Exception):
        PRESETS["fig3"].gamma = 2.0
