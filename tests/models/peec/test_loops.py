"""Bars, incidence and the loop inductance matrix (docs/theory/peec.md §2, §5 T2/T3)."""

import numpy as np
import pytest

from rebcosim.models.common import CouplingGrid
from rebcosim.models.common.materials import MU0
from rebcosim.models.peec.loops import build_bars, loop_system

TAPE = dict(length=45e-3, width=4e-3)


@pytest.fixture(scope="module")
def system10():
    return loop_system(CouplingGrid(nw=10, nl=45, **TAPE))


def test_bars_tile_the_tape_twice():
    grid = CouplingGrid(nw=3, nl=4, length=4e-3, width=3e-3)
    bars = build_bars(grid)
    area = (bars.rect[:, 1] - bars.rect[:, 0]) * (bars.rect[:, 3] - bars.rect[:, 2])
    # x-bars tile the tape once, y-bars once (docs/theory/peec.md §2)
    assert area[: bars.n_x].sum() == pytest.approx(12e-6, rel=1e-12)
    assert area[bars.n_x :].sum() == pytest.approx(12e-6, rel=1e-12)


def test_current_is_divergence_free(system10):
    grid, bars = system10.grid, system10.bars
    current = np.random.default_rng(0).normal(0, 10, grid.n_cells)
    ib = system10.incidence @ current
    # net current through every cross-section x = const (x-bars of one column) and y = const is 0 (T12)
    per_column = ib[: bars.n_x].reshape(grid.nl, grid.nw + 1).sum(axis=1)
    per_row = ib[bars.n_x :].reshape(grid.nl + 1, grid.nw).sum(axis=0)
    assert np.max(np.abs(per_column)) < 1e-12 * np.abs(current).max()
    assert np.max(np.abs(per_row)) < 1e-12 * np.abs(current).max()


def test_inductance_is_spd(system10):
    lmat = system10.inductance
    assert np.array_equal(lmat, lmat.T)
    np.linalg.cholesky(lmat)  # raises LinAlgError unless positive definite


def test_self_field_of_square_loop_at_its_centre():
    grid = CouplingGrid(nw=1, nl=1, length=1e-3, width=1e-3)
    bz = loop_system(grid).self_field[0, 0]
    assert bz == pytest.approx(2 * np.sqrt(2) * MU0 / (np.pi * 1e-3), rel=1e-12)  # textbook: B = 2√2 μ0 I/(π s)


def _meissner(system, b_perp=1e-3):
    current = np.linalg.solve(system.inductance, -system.areas * b_perp)  # L I = −ΔΦ, lossless
    grid = system.grid
    mid = np.arange(grid.nw) + (grid.nl // 2) * grid.nw
    return -(current[mid] * system.areas[mid]).sum() / grid.hx, -(current * system.areas).sum()


def test_t2_meissner_mid_length_moment_10x45(system10):
    m_mid, _ = _meissner(system10)
    # πa²B/μ0 = 1.000e-2 A·m; 4 % at nx = 10 (docs/theory/peec.md §5 T2; the discretisation is +3.5 % there, §2)
    assert m_mid == pytest.approx(np.pi * 4e-6 * 1e-3 / MU0, rel=0.04)


@pytest.mark.slow
@pytest.mark.ci
def test_t2_t3_meissner_moments_20x90():
    m_mid, m_total = _meissner(loop_system(CouplingGrid(nw=20, nl=90, **TAPE)))
    assert m_mid == pytest.approx(np.pi * 4e-6 * 1e-3 / MU0, rel=0.01)  # T2: 1 % at nx ≥ 20
    assert m_total == pytest.approx(4.30e-4, rel=0.01)  # T3: a regression value (docs/theory/peec.md §5)


def test_cache_returns_same_object_and_disk_roundtrip(tmp_path):
    grid = CouplingGrid(nw=3, nl=5, length=5e-3, width=3e-3)
    first = loop_system(grid, cache_dir=tmp_path)
    assert loop_system(grid) is first
    files = list(tmp_path.glob("*.npz"))
    assert len(files) == 1
    with np.load(files[0]) as data:
        assert np.array_equal(data["inductance"], first.inductance)
