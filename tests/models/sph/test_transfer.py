"""Cell ↔ particle transfer: force and torque conservation to round-off, exact rigid-rotation angles."""

import numpy as np
import pytest

from rebcosim.models.common import CouplingGrid, ModelInputError
from rebcosim.models.sph.shell.transfer import CellMap, cell_membership


def _tape_particles(nx=18, ny=8, nz=3, length=45e-3, width=4e-3, thick=50e-6):
    # cell-centred lattice on the tape, docs/design.md §3.1 frame (y centred, z through the thickness)
    xs = (np.arange(nx) + 0.5) * length / nx
    ys = (np.arange(ny) + 0.5) * width / ny - width / 2
    zs = (np.arange(nz) + 0.5) * thick / nz - thick / 2
    return np.stack(np.meshgrid(xs, ys, zs, indexing="ij"), -1).reshape(-1, 3)


def _rot_x(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


@pytest.fixture
def setup():
    grid = CouplingGrid(nw=2, nl=9, length=45e-3, width=4e-3)
    x = _tape_particles()
    rng = np.random.default_rng(11)
    mass = rng.uniform(0.5, 1.5, x.shape[0]) * 1e-9
    return grid, x, mass


def test_membership_uses_reference_xy(setup):
    grid, x, _ = setup
    k = cell_membership(grid, x)
    assert np.bincount(k, minlength=grid.n_cells).tolist() == [4 * 2 * 3] * grid.n_cells  # 18/9 × 8/2 × 3


def test_spreading_conserves_force_and_torque(setup):
    grid, x, mass = setup
    cells = CellMap(grid, x, mass)
    rng = np.random.default_rng(4)
    fk = rng.normal(size=(grid.n_cells, 3))
    mk = rng.normal(size=(grid.n_cells, 3)) * 1e-4
    xc = x @ _rot_x(0.2).T + rng.normal(size=x.shape) * 1e-6  # a deformed configuration
    f = cells.spread(fk, x=xc, moments=mk)
    c = cells.centroids(xc)
    for k in range(grid.n_cells):
        sel = cells.cell_of == k
        assert np.allclose(f[sel].sum(axis=0), fk[k], rtol=0, atol=1e-14)  # round-off of ~24 terms of O(1)
        torque = np.cross(xc[sel] - c[k], f[sel]).sum(axis=0)
        assert np.allclose(torque, mk[k], rtol=0, atol=1e-15)
    # total torque about the tape axis = Σ c_k × F_k + Σ M_k (force at the centroid plus the couple)
    total = np.cross(xc, f).sum(axis=0)
    assert np.allclose(total, np.cross(c, fk).sum(axis=0) + mk.sum(axis=0), rtol=1e-12, atol=1e-16)


def test_rigid_rotation_reports_theta_in_every_cell(setup):
    grid, x, mass = setup
    cells = CellMap(grid, x, mass)
    for theta0 in (0.0, 0.3, -1.2, np.pi / 2, 3.0):
        xc = x @ _rot_x(theta0).T + np.array([1e-3, -2e-4, 5e-4])  # rotation about x plus a translation
        assert np.allclose(cells.rotations(xc), theta0, rtol=0, atol=1e-13)  # exact up to round-off


def test_flat_cell_rotation_uses_the_width(setup):
    # a mid-surface (shell) layer: particles only at z = 0 still define θ through their spread across y
    grid, x, mass = setup
    mid = np.abs(x[:, 2]) < 1e-9
    cells = CellMap(grid, x[mid], mass[mid])
    assert np.allclose(cells.rotations(x[mid] @ _rot_x(0.4).T), 0.4, atol=1e-13)


def test_empty_cell_and_degenerate_cell_are_reported():
    grid = CouplingGrid(nw=4, nl=9, length=45e-3, width=4e-3)
    with pytest.raises(ModelInputError, match="hold no particle"):
        CellMap(grid, _tape_particles(ny=2), np.ones(18 * 2 * 3))
    line = np.column_stack([np.linspace(1e-3, 44e-3, 9), np.zeros(9), np.zeros(9)])
    cells = CellMap(CouplingGrid(nw=1, nl=9, length=45e-3, width=4e-3), line, np.ones(9))
    with pytest.raises(ModelInputError, match="undefined"):
        cells.rotations(line)
