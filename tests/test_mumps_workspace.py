"""The corrector's MUMPS factorisation survives a workspace estimate that falls short."""
import numpy as np
import pytest
from petsc4py import PETSc

from bifurcation.continuation import ContinuationSettings, continuation
from forms.parameters import preset
from forms.spatial import Domain, spatial_model

OPTION = "bif_corrector_mat_mumps_icntl_14"


@pytest.fixture
def workspace_option():
    options = PETSc.Options()
    before = options.getString(OPTION) if options.hasName(OPTION) else None
    yield options
    if before is None:
        options.delValue(OPTION)
    else:
        options[OPTION] = before


def _branch(options, relaxation):
    # an elastic gas (R = 0) on a long interval next to the bulk spinodal: the border's zero block
    # delays pivots beyond what the analysis estimated (INFOG(1) = -9 without extra workspace)
    options[OPTION] = relaxation
    model = spatial_model(preset("fig3", R=0.0), Domain(1, "interval", 400.0, None, 1600, 1), 0.79, 0.9)
    return continuation(model.problem, "f", (0.79, 0.80), ContinuationSettings(step=0.01, max_step=0.01))


def test_a_workspace_shortfall_is_refactorised_with_more_and_changes_nothing(workspace_option):
    short = _branch(workspace_option, 0)
    assert short.stop_reason == "parameter bound"
    # the retries' larger workspace was the solver's own: the user's option is as it was
    assert short.counts.get("workspace_retries", 0) >= 1 and workspace_option.getInt(OPTION) == 0
    generous = _branch(workspace_option, 400)
    assert generous.counts.get("workspace_retries", 0) == 0
    assert len(short.points) == len(generous.points)
    assert np.allclose(short.values("p"), generous.values("p"), rtol=1e-12, atol=0)
