"""Small particle bodies shared by the SPH tests."""

import numpy as np
import pytest


def _lattice(counts, dx, origin=None):
    """Cell-centred lattice: counts (n0, n1[, n2]) particles of spacing dx [m], starting at origin + dx/2."""
    origin = np.zeros(len(counts)) if origin is None else np.asarray(origin, dtype=float)
    axes = [origin[k] + (np.arange(n) + 0.5) * dx for k, n in enumerate(counts)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(counts))


@pytest.fixture
def lattice():
    """The lattice builder: lattice(counts, dx, origin=None) -> (N, d) positions [m]."""
    return _lattice
