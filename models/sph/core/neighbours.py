"""Fixed-radius neighbour search: cell-linked list → CSR neighbour lists (docs/theory/sph.md §1.2).

Particles are binned into cubic cells of edge ``radius`` (counting sort), then each particle gathers the
particles of the 3^d surrounding cells whose distance is below ``radius``. Two passes (count, then fill) write
each particle's own CSR row, so the ``prange`` loops are race-free and the result does not depend on the
number of threads; every row is sorted by neighbour index.

Result: ``nbr_ptr`` (N+1,) int64 and ``nbr_idx`` (nnz,) int64 — the neighbours of particle a are
``nbr_idx[nbr_ptr[a]:nbr_ptr[a+1]]``; the lists are symmetric (b ∈ N(a) ⇔ a ∈ N(b)) and exclude a itself
unless ``include_self``.

>>> import numpy as np
>>> nb = find_neighbours(np.array([[0.0, 0.0], [1.0, 0.0], [3.0, 0.0]]), radius=1.5)
>>> nb.nbr_ptr.tolist(), nb.nbr_idx.tolist()
([0, 1, 2, 2], [1, 0])
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from ...common.errors import ModelInputError

OK = 0
NONFINITE = 1  # a coordinate is NaN or infinite

_MAX_CELLS = 50_000_000  # cells of the bounding grid; beyond this the radius is far too small for the extent


@dataclass(frozen=True)
class Neighbours:
    """CSR neighbour lists.

    nbr_ptr : (N+1,) int64 — row pointers
    nbr_idx : (nnz,) int64 — neighbour indices, each row sorted
    radius : float — search radius [m]
    """

    nbr_ptr: np.ndarray
    nbr_idx: np.ndarray
    radius: float

    @property
    def n(self) -> int:
        """Number of particles."""
        return self.nbr_ptr.shape[0] - 1

    @property
    def n_pairs(self) -> int:
        """Number of (ordered) pairs stored."""
        return int(self.nbr_idx.shape[0])

    def counts(self) -> np.ndarray:
        """(N,) neighbour count of each particle."""
        return np.diff(self.nbr_ptr)

    def owners(self) -> np.ndarray:
        """(nnz,) the particle a of each stored pair (a, nbr_idx[p])."""
        return np.repeat(np.arange(self.n, dtype=np.int64), self.counts())

    def reverse(self) -> np.ndarray:
        """(nnz,) index of the pair (b, a) for each pair (a, b); the lists are symmetric."""
        return _reverse_pairs(self.nbr_ptr, self.nbr_idx)


@njit(cache=True)
def _bin(x, lo, radius, ncell, order, cell_start):
    """Counting sort of particles by cell; returns status. ``order`` lists particles cell by cell."""
    n, dim = x.shape
    cell = np.empty(n, dtype=np.int64)
    counts = np.zeros(cell_start.shape[0], dtype=np.int64)
    for a in range(n):
        c = 0
        stride = 1
        for k in range(dim):
            v = x[a, k]
            if not np.isfinite(v):
                return NONFINITE
            ik = int((v - lo[k]) / radius)
            if ik >= ncell[k]:
                ik = ncell[k] - 1
            if ik < 0:
                ik = 0
            c += ik * stride
            stride *= ncell[k]
        cell[a] = c
        counts[c + 1] += 1
    for c in range(1, counts.shape[0]):
        counts[c] += counts[c - 1]
    cell_start[:] = counts
    fill = counts.copy()
    for a in range(n):
        order[fill[cell[a]]] = a
        fill[cell[a]] += 1
    return OK


@njit(cache=True)
def _scan(a, x, radius2, ncell, lo, radius, order, cell_start, include_self, out, write):
    """Count (write=False) or write the neighbours of particle a into ``out``; returns the count."""
    dim = x.shape[1]
    ic = np.zeros(3, dtype=np.int64)
    for k in range(dim):
        ik = int((x[a, k] - lo[k]) / radius)
        ic[k] = min(max(ik, 0), ncell[k] - 1)
    count = 0
    lo_y = -1 if dim > 1 else 0
    hi_y = 1 if dim > 1 else 0
    lo_z = -1 if dim > 2 else 0
    hi_z = 1 if dim > 2 else 0
    nx = ncell[0]
    ny = ncell[1] if dim > 1 else 1
    nz = ncell[2] if dim > 2 else 1
    for dz in range(lo_z, hi_z + 1):
        jz = ic[2] + dz
        if jz < 0 or jz >= nz:
            continue
        for dy in range(lo_y, hi_y + 1):
            jy = ic[1] + dy
            if jy < 0 or jy >= ny:
                continue
            for dx in range(-1, 2):
                jx = ic[0] + dx
                if jx < 0 or jx >= nx:
                    continue
                c = jx + nx * (jy + ny * jz)
                for s in range(cell_start[c], cell_start[c + 1]):
                    b = order[s]
                    if b == a and not include_self:
                        continue
                    r2 = 0.0
                    for k in range(dim):
                        d = x[a, k] - x[b, k]
                        r2 += d * d
                    if r2 < radius2:
                        if write:
                            out[count] = b
                        count += 1
    return count


@njit(cache=True, parallel=True)
def _neighbours_csr(x, lo, radius, ncell, include_self, nbr_ptr):
    """Two-pass CSR build; fills ``nbr_ptr`` and returns (status, nbr_idx)."""
    n = x.shape[0]
    ntot = 1
    for k in range(x.shape[1]):
        ntot *= ncell[k]
    order = np.empty(n, dtype=np.int64)
    cell_start = np.zeros(ntot + 1, dtype=np.int64)
    status = _bin(x, lo, radius, ncell, order, cell_start)
    if status != OK:
        return status, np.empty(0, dtype=np.int64)
    radius2 = radius * radius
    dummy = np.empty(0, dtype=np.int64)
    counts = np.empty(n, dtype=np.int64)
    for a in prange(n):
        counts[a] = _scan(a, x, radius2, ncell, lo, radius, order, cell_start, include_self, dummy, False)
    nbr_ptr[0] = 0
    for a in range(n):
        nbr_ptr[a + 1] = nbr_ptr[a] + counts[a]
    nbr_idx = np.empty(nbr_ptr[n], dtype=np.int64)
    for a in prange(n):
        row = nbr_idx[nbr_ptr[a] : nbr_ptr[a + 1]]
        _scan(a, x, radius2, ncell, lo, radius, order, cell_start, include_self, row, True)
        row.sort()
    return OK, nbr_idx


@njit(cache=True, parallel=True)
def _reverse_pairs(nbr_ptr, nbr_idx):
    n = nbr_ptr.shape[0] - 1
    rev = np.full(nbr_idx.shape[0], -1, dtype=np.int64)
    for a in prange(n):
        for p in range(nbr_ptr[a], nbr_ptr[a + 1]):
            b = nbr_idx[p]
            row = nbr_idx[nbr_ptr[b] : nbr_ptr[b + 1]]
            q = np.searchsorted(row, a)
            if q < row.shape[0] and row[q] == a:
                rev[p] = nbr_ptr[b] + q
    return rev


def find_neighbours(x, radius: float, include_self: bool = False) -> Neighbours:
    """All pairs closer than ``radius`` as CSR lists.

    Parameters
    ----------
    x : (N, dim) float — positions [m], dim = 1, 2 or 3
    radius : float — search radius [m] (the kernel support); pairs with r < radius are kept
    include_self : bool — also list each particle as its own neighbour

    Raises ``ModelInputError`` for a bad shape, a non-positive radius or non-finite positions.
    """
    x = np.ascontiguousarray(np.asarray(x, dtype=float))
    if x.ndim != 2 or x.shape[1] not in (1, 2, 3):
        raise ModelInputError(f"positions must have shape (N, dim) with dim in 1..3, got {x.shape}")
    if not (radius > 0 and np.isfinite(radius)):
        raise ModelInputError(f"radius must be a positive length in metres, got {radius!r}")
    n = x.shape[0]
    if n == 0:
        return Neighbours(np.zeros(1, dtype=np.int64), np.zeros(0, dtype=np.int64), float(radius))
    if not np.all(np.isfinite(x)):
        raise ModelInputError(f"positions contain {int((~np.isfinite(x)).sum())} non-finite value(s)")
    lo = x.min(axis=0)
    extent = x.max(axis=0) - lo
    ncell = np.maximum(1, np.floor(extent / radius).astype(np.int64) + 1)
    if np.prod(ncell.astype(float)) > _MAX_CELLS:
        raise ModelInputError(
            f"radius = {radius!r} m is too small for the particle extent {extent.tolist()} m "
            f"({int(np.prod(ncell.astype(float)))} cells > {_MAX_CELLS})"
        )
    nbr_ptr = np.empty(n + 1, dtype=np.int64)
    status, nbr_idx = _neighbours_csr(x, lo, float(radius), ncell, bool(include_self), nbr_ptr)
    if status == NONFINITE:
        raise ModelInputError("positions contain non-finite values")
    if status != OK:
        raise RuntimeError(f"neighbour search failed with status {status}")
    return Neighbours(nbr_ptr, nbr_idx, float(radius))
