"""The PEEC memory estimate against the peak that tracemalloc measures (numpy's allocations are traced)."""

import tracemalloc

import numpy as np
import pytest

from rebcosim.models.common import CouplingGrid, ModelInputError
from rebcosim.models.peec import FieldHistory, PeecConfig, PeecModel
from rebcosim.models.peec import forces as peec_forces
from rebcosim.models.peec.model import memory_estimate

# a tape length no other test uses, so the loop system (L, self-field, L⁻¹) is built here, under tracemalloc,
# and not taken from the in-process cache
LENGTH, WIDTH = 41e-3, 4e-3


def _run(nw, nl):
    """What an FMU with kmag_mode = block does, plus L⁻¹ (kmag_mode = cell): everything the estimate counts."""
    grid = CouplingGrid(nw=nw, nl=nl, length=LENGTH, width=WIDTH)
    model = PeecModel(grid, PeecConfig(field=FieldHistory.seed_cycle(1.0, 1 / 60, np.radians(18))))
    theta = np.full(grid.n_cells, 0.01)
    model.step(0.0, 12.0, theta)
    model.kmag(theta, mode="cell")
    model.step(12.0, 12.0, theta)
    peec_forces.section_split(model.stiffness_matrix(theta, dt=12.0), nw)
    return model


@pytest.mark.parametrize("nw, nl", [(10, 45), (20, 45)])
def test_estimate_matches_the_measured_peak(nw, nl):
    _run(2, 5)  # imports and numba's cached kernels loaded before tracing
    tracemalloc.start()
    try:
        _run(nw, nl)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    # the estimate counts whole N × N matrices (7.5 of them); which numpy temporaries overlap at the peak can
    # shift it by about one matrix either way (13 %); measured: 1.04 (10 × 45) and 1.02 (20 × 45)
    assert 0.8 < peak / memory_estimate(nw, nl) < 1.25


def test_estimate_grows_as_n_squared_and_with_the_factor_precision():
    # every term is an N × N matrix: twice the cells, four times the bytes
    assert memory_estimate(20, 90) == 4 * memory_estimate(10, 90)
    # the Newton work array in double precision: one float64 matrix instead of half of one (7.5 → 8 matrices)
    assert memory_estimate(10, 45, "double") / memory_estimate(10, 45) == pytest.approx(8 / 7.5)
    with pytest.raises(ModelInputError, match="factor_precision must be one of"):
        memory_estimate(10, 45, "half")
