"""The shell's memory estimate against the peak that tracemalloc measures over one step."""

import tracemalloc

import numpy as np
import pytest

from rebcosim.models.common import CouplingGrid, TapeGeometry
from rebcosim.models.sph.shell.model import ShellConfig, ShellModel, memory_estimate


def _twist(nw, nl, dx):
    """One static step of the seed tape under an antisymmetric lift across the width (a twist)."""
    grid = CouplingGrid(nw=nw, nl=nl, length=45e-3, width=4e-3)
    model = ShellModel(grid, config=ShellConfig(dx=dx))
    forces = np.zeros((grid.n_cells, 3))
    forces[:, 2] = 1e-4 * np.sign(np.arange(grid.n_cells) % nw - (nw - 1) / 2)
    model.step(0.0, 1.0, forces)
    return model


@pytest.mark.parametrize("dx", [250e-6, 125e-6])
def test_estimate_matches_the_measured_peak(dx):
    _twist(10, 45, dx)  # the same step untraced first: numba compiles (or loads) every kernel it takes, parallel ones
    # included (a cold cache would otherwise put the compiler's own allocations into the peak: 80 MB against 57 MB)
    tracemalloc.start()
    try:
        _twist(10, 45, dx)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    # one tangent copy more or less alive at the peak (a step that factorises once, or chord steps) is 16 % of the
    # peak at 125 µm; measured: 0.98 (250 µm) and 1.00 (125 µm)
    assert 0.8 < peak / memory_estimate(TapeGeometry(), dx) < 1.25


def test_band_term_follows_band_py():
    # at 1 µm the band factor dominates: 8·(kd + 1)·6·n_f bytes with kd = 6 (2 ny + 2) + 5, ny = 4000 particles
    # across the 4 mm width and n_f = 25000 × 4000 free ones (25 mm between the 10 mm clips)
    kd = 6 * (2 * 4000 + 2) + 5
    band = 8 * (kd + 1) * 6 * 25000 * 4000
    assert memory_estimate(TapeGeometry(), 1e-6) == pytest.approx(band, rel=0.02)  # tangent, particles: 1.1 %
