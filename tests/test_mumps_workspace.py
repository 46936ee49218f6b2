"""The corrector's MUMPS factorisation survives a workspace estimate that falls short."""
import numpy as np
import pytest
from petsc4py import PETSc

from bifurcation.continuation import ContinuationSettings, continuation
from bifurcation.errors import ConvergenceError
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


def _model(options, relaxation):
    # an elastic gas (R = 0) on a long interval next to the bulk spinodal: the border's zero block
    # delays pivots beyond what the analysis estimated (INFOG(1) = -9 without extra workspace)
    options[OPTION] = relaxation
    return spatial_model(preset("fig3", R=0.0), Domain(1, "interval", 400.0, None, 1600, 1), 0.79, 0.9)


def _branch(options, relaxation, model=None):
    model = _model(options, relaxation) if model is None else model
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


@pytest.mark.mpi
def test_a_workspace_retry_that_cannot_fit_in_memory_fails_with_its_need(workspace_option, monkeypatch):
    # MUMPS's analysis estimates this factorisation at about 1 MB: with 1 MB left, the
    # doubled workspace cannot fit, and the solve fails naming it instead of allocating it; the
    # continuation says where it stopped and why
    import bifurcation.resources

    model = _model(workspace_option, 0)  # the mesh is built while the memory is there
    monkeypatch.setattr(bifurcation.resources, "available_bytes", lambda: 1e6)
    with pytest.raises(ConvergenceError, match=r"ICNTL\(14\) = 40 would need up to .* GB on this node, which has 0.001 GB"):
        _branch(workspace_option, 0, model)
