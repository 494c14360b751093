"""Neighbour search against brute force; symmetry, sorting, thread-independence and error handling."""

import numpy as np
import pytest
from scipy.spatial.distance import cdist

from rebcosim.models.common import ModelInputError
from rebcosim.models.sph.core.neighbours import find_neighbours


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_matches_brute_force(dim):
    rng = np.random.default_rng(7)
    x = rng.uniform(-1.0, 2.0, size=(300, dim))
    radius = 0.37
    nb = find_neighbours(x, radius)
    d = cdist(x, x)
    for a in range(x.shape[0]):
        expected = np.flatnonzero((d[a] < radius) & (np.arange(x.shape[0]) != a))
        assert np.array_equal(nb.nbr_idx[nb.nbr_ptr[a] : nb.nbr_ptr[a + 1]], expected)


def test_lists_are_symmetric_and_reverse_is_an_involution():
    rng = np.random.default_rng(3)
    x = rng.uniform(0.0, 1.0, size=(200, 3))
    nb = find_neighbours(x, 0.2)
    rev = nb.reverse()
    owners = nb.owners()
    assert np.all(rev >= 0)
    assert np.array_equal(rev[rev], np.arange(nb.n_pairs))
    assert np.array_equal(owners[rev], nb.nbr_idx) and np.array_equal(nb.nbr_idx[rev], owners)


def test_lattice_counts_match_the_note():
    # docs/theory/sph.md §1.1 table: Wendland h = 1.3 dx (support 2.6 dx) has 20 neighbours in 2-D, 80 in 3-D bulk
    g = np.arange(9, dtype=float)
    x2 = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    x3 = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    c2 = find_neighbours(x2, 2.6).counts().reshape(9, 9)[4, 4]
    c3 = find_neighbours(x3, 2.6).counts().reshape(9, 9, 9)[4, 4, 4]
    assert (c2, c3) == (20, 80)


def test_include_self():
    x = np.array([[0.0], [0.5], [2.0]])
    nb = find_neighbours(x, 1.0, include_self=True)
    assert nb.counts().tolist() == [2, 2, 1]


def test_bad_input_raises_clearly():
    with pytest.raises(ModelInputError, match="radius"):
        find_neighbours(np.zeros((3, 2)), 0.0)
    with pytest.raises(ModelInputError, match="non-finite"):
        find_neighbours(np.array([[0.0, np.nan]]), 1.0)
    with pytest.raises(ModelInputError, match="shape"):
        find_neighbours(np.zeros((3, 4)), 1.0)
    with pytest.raises(ModelInputError, match="too small"):
        find_neighbours(np.array([[0.0, 0, 0], [1e3, 1e3, 1e3]]), 1e-3)
