"""The coupling grid of docs/design.md §3.1: cell numbering, geometry, and errors."""

import numpy as np
import pytest

from rebcosim.models.common import CouplingGrid


def test_cell_numbering_is_row_major_across_width():
    # docs/design.md §3.1: k = j·nw + i (0-based here; the FMUs add 1)
    g = CouplingGrid(nw=10, nl=45, length=45e-3, width=4e-3)
    k = np.arange(g.n_cells)
    i, j = g.cell_ij(k)
    assert np.array_equal(g.cell_index(i, j), k)
    c = g.centroids()
    # cell 0 is at the first x and the most negative y; cell 1 is its neighbour across the width
    assert c[1, 0] == pytest.approx(c[0, 0]) and c[1, 1] > c[0, 1]
    assert c[g.nw, 0] > c[0, 0] and c[g.nw, 1] == pytest.approx(c[0, 1])


def test_locate_inverts_centroids():
    g = CouplingGrid(nw=7, nl=13, length=45e-3, width=4e-3)
    c = g.centroids()
    assert np.array_equal(g.locate(c[:, 0], c[:, 1]), np.arange(g.n_cells))


def test_areas_tile_the_tape():
    g = CouplingGrid(nw=20, nl=90, length=45e-3, width=4e-3)
    assert g.cell_areas().sum() == pytest.approx(45e-3 * 4e-3, rel=1e-12)  # exact tiling, round-off only


@pytest.mark.parametrize("text", ["10", "10x", "ax45", "10*45"])
def test_parse_rejects_bad_spelling(text):
    with pytest.raises(ValueError, match="NWxNL"):
        CouplingGrid.parse(text, length=45e-3, width=4e-3)


def test_locate_rejects_points_off_the_tape():
    g = CouplingGrid(nw=10, nl=45, length=45e-3, width=4e-3)
    with pytest.raises(ValueError, match="outside"):
        g.locate([0.05], [0.0])
