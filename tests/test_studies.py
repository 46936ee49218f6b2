"""The study scripts, run shortened as CI runs them, each checked on the number it is about."""
import json

import numpy as np
import pytest

from studies import fig1, fig2

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _outputs(tmp_path, name):
    data = json.loads((tmp_path / f"{name}.json").read_text())
    assert (tmp_path / f"{name}.png").read_bytes()[:8] == PNG_SIGNATURE
    return data


def test_fig1_temperatures_and_pressure(tmp_path):
    fig1.main(["--out", str(tmp_path), "--quick"])
    data = _outputs(tmp_path, "fig1")
    assert data["max_residual"] < 1e-12
    ratio = np.asarray(data["E_v_over_T_h"])
    assert ratio[0] > 10 * ratio[-1]  # the vertical energy dominates at weak driving
    # T_v/T_h decreases towards 1 + R/c from above as Gamma grows (Eq. 6).
    far = np.asarray(data["far_T_v_over_T_h"])
    limit = data["large_gamma_limit_T_v_over_T_h"]
    assert np.all(np.diff(far) < 0) and np.all(far > limit) and far[-1] - limit < 1e-3
    # "For large Gamma the pressure increases linearly with Gamma."
    assert data["pressure_exponent_in_linear_range"] == pytest.approx(1.0, abs=0.05)


def test_fig2_negative_compressibility(tmp_path):
    fig2.main(["--out", str(tmp_path), "--quick"])
    data = _outputs(tmp_path, "fig2")
    assert data["max_residual"] < 1e-12
    assert data["slope_vs_finite_difference"] < 1e-6
    f, p = np.asarray(data["f"]), np.asarray(data["p"])
    peak = data["p_max"]
    # The located maximum is the sampled one, refined: within one sample spacing and above all samples.
    i = np.argmax(p)
    assert f[i - 1] < peak["f"] < f[i + 1] and peak["p"] >= p.max()
    (interval,) = data["negative_compressibility"]
    assert abs(interval["f_start"] - peak["f"]) < 1e-10  # the engine's event against the 0D root of dp/df
    assert np.all(np.asarray(data["dp_df"])[f > peak["f"]] < 0)


def test_phase_diagram_study(tmp_path):
    from studies import phase_diagram

    phase_diagram.main(["--out", str(tmp_path), "--quick"])
    data = _outputs(tmp_path, "phase_diagram")
    for name in ("phase_diagram_fig3.png", "phase_diagram_fig3.pdf"):
        assert (tmp_path / name).stat().st_size > 1000
    checks = data["checks"]
    assert checks["binodal_increasing_in_gamma"] and checks["binodal_on_gas_side_of_spinodal"]
    assert checks["largest_binodal_error"] < 1e-9
    # Both curves reach close packing like (Gamma_c - Gamma)^2, the dominant-balance exponent
    # derived in the study's docstring (R > 0; for R = 0 the corrections are larger).
    approach = data["critical_approach"]["R = 0.0885"]
    assert approach["nu_spinodal"] == pytest.approx(2.0, abs=0.05)
    assert approach["nu_binodal"] == pytest.approx(2.0, abs=0.05)
