"""Bars, loop–bar incidence and the loop inductance matrix L = Cᵀ M C of the tape's sheet (docs/theory/peec.md §2).

Each cell k of the :class:`~..common.CouplingGrid` is one minor loop carrying the loop current I_k (the stream
function T, counter-clockwise about the reference normal +z). Every grid edge is a current bar:

- *x-bars* (current along x) sit on the edges y = y_e, e = 0..nw, spanning one cell along x; their width is
  [y_e − hy/2, y_e + hy/2] clipped to the tape, so the two edge bars have half width. Current
  I = I(e, j) − I(e−1, j) with I = 0 outside the tape (K_x = ∂T/∂y).
- *y-bars* (current along y) sit on the edges x = x_f, f = 0..nl, spanning one cell along y, with x-width
  [x_f − hx/2, x_f + hx/2] clipped to the tape. Current I = I(i, f−1) − I(i, f) (K_y = −∂T/∂x).

The bar currents are I_b = C I. x- and y-bars are orthogonal, so L = Cxᵀ Mx Cx + Cyᵀ My Cy with the partial
inductances of :mod:`.inductance`; L is dense and SPD, built once per geometry and cached (in process, and
optionally as an ``.npz`` file).

Also here: the self-field matrix (normal field at the cell centres from unit loop currents; each loop is its
boundary filament, Biot–Savart for straight segments) used for Kc(B⊥) and the self-field forces.

>>> from rebcosim.models.common import CouplingGrid
>>> bars = build_bars(CouplingGrid(nw=2, nl=3, length=3e-3, width=2e-3))
>>> bars.n_x, bars.n_y, bars.n_bars   # (nw+1)·nl x-bars, nw·(nl+1) y-bars
(9, 8, 17)
"""

from __future__ import annotations

import hashlib
import pathlib
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from scipy import sparse

from ..common.grid import CouplingGrid
from ..common.materials import MU0
from .inductance import FAR_FIELD_RATIO, partial_inductance

CACHE_VERSION = 1  # bump when the discretisation changes, so stale .npz caches are not read


@dataclass(frozen=True)
class Bars:
    """The current bars of a grid (x-bars first, then y-bars).

    direction : (nb,) int — 0: current along x, 1: current along the width (y)
    loops : (nb, 2) int — the (up to two) loops whose currents flow through the bar, −1 for none
    signs : (nb, 2) float — I_b = signs[b, 0]·I[loops[b, 0]] + signs[b, 1]·I[loops[b, 1]]
    length : (nb,) float — bar length along its current [m]
    width : (nb,) float — bar width across its current [m]
    midpoint : (nb, 2) float — midpoint (x, y) of the grid edge the bar sits on [m]
    rect : (nb, 4) float — bar rectangle (x1, x2, y1, y2) in the reference plane [m]
    cell_weights : (nb, 2) float — weights that spread a bar's force onto ``cells[b]``; they keep the sum and
        the first moment about the bar's edge midpoint (linear extrapolation at the tape boundary)
    cells : (nb, 2) int — the two cells that receive the bar's force (``cell_weights`` may be 0)
    """

    n_x: int
    n_y: int
    direction: np.ndarray
    loops: np.ndarray
    signs: np.ndarray
    length: np.ndarray
    width: np.ndarray
    midpoint: np.ndarray
    rect: np.ndarray
    cells: np.ndarray
    cell_weights: np.ndarray

    @property
    def n_bars(self) -> int:
        return self.n_x + self.n_y

    def incidence(self, n_loops: int) -> sparse.csr_matrix:
        """(nb, N) sparse incidence C with I_b = C I."""
        rows = np.repeat(np.arange(self.n_bars), 2)
        cols = self.loops.ravel()
        vals = self.signs.ravel()
        keep = cols >= 0
        return sparse.csr_matrix((vals[keep], (rows[keep], cols[keep])), shape=(self.n_bars, n_loops))


def _spread(index: int, count: int) -> tuple[tuple[int, int], tuple[float, float]]:
    """Cells (along one direction) and weights for a force at edge ``index`` (0..count) between cells."""
    if count == 1:
        return (0, 0), (1.0, 0.0)
    if index == 0:
        return (0, 1), (1.5, -0.5)
    if index == count:
        return (count - 1, count - 2), (1.5, -0.5)
    return (index - 1, index), (0.5, 0.5)


def build_bars(grid: CouplingGrid) -> Bars:
    """The x- and y-bars of ``grid`` with their incidence, sizes and force-spreading weights."""
    nw, nl, hx, hy = grid.nw, grid.nl, grid.hx, grid.hy
    xe, ye = grid.x_edges(), grid.y_edges()
    half_w = 0.5 * grid.width
    n_x, n_y = (nw + 1) * nl, nw * (nl + 1)
    nb = n_x + n_y
    direction = np.zeros(nb, dtype=np.int64)
    loops = -np.ones((nb, 2), dtype=np.int64)
    signs = np.zeros((nb, 2))
    length = np.zeros(nb)
    width = np.zeros(nb)
    midpoint = np.zeros((nb, 2))
    rect = np.zeros((nb, 4))
    cells = np.zeros((nb, 2), dtype=np.int64)
    weights = np.zeros((nb, 2))
    b = 0
    for j in range(nl):  # x-bars: edge e across the width, column j along the length
        for e in range(nw + 1):
            direction[b] = 0
            if e < nw:
                loops[b, 0], signs[b, 0] = grid.cell_index(e, j), 1.0
            if e > 0:
                loops[b, 1], signs[b, 1] = grid.cell_index(e - 1, j), -1.0
            y1, y2 = max(ye[e] - 0.5 * hy, -half_w), min(ye[e] + 0.5 * hy, half_w)
            rect[b] = (xe[j], xe[j + 1], y1, y2)
            length[b], width[b] = hx, y2 - y1
            midpoint[b] = (0.5 * (xe[j] + xe[j + 1]), ye[e])
            (i0, i1), (w0, w1) = _spread(e, nw)
            cells[b] = (grid.cell_index(i0, j), grid.cell_index(i1, j))
            weights[b] = (w0, w1)
            b += 1
    for f in range(nl + 1):  # y-bars: edge f along the length, row i across the width
        for i in range(nw):
            direction[b] = 1
            if f > 0:
                loops[b, 0], signs[b, 0] = grid.cell_index(i, f - 1), 1.0
            if f < nl:
                loops[b, 1], signs[b, 1] = grid.cell_index(i, f), -1.0
            x1, x2 = max(xe[f] - 0.5 * hx, 0.0), min(xe[f] + 0.5 * hx, grid.length)
            rect[b] = (x1, x2, ye[i], ye[i + 1])
            length[b], width[b] = hy, x2 - x1
            midpoint[b] = (xe[f], 0.5 * (ye[i] + ye[i + 1]))
            (j0, j1), (w0, w1) = _spread(f, nl)
            cells[b] = (grid.cell_index(i, j0), grid.cell_index(i, j1))
            weights[b] = (w0, w1)
            b += 1
    return Bars(n_x, n_y, direction, loops, signs, length, width, midpoint, rect, cells, weights)


@njit(cache=True)
def _segment_bz(ax, ay, bx, by, px, py) -> float:
    """z-field [T per A] at a coplanar point (px, py) of a straight filament from a to b (Biot–Savart).

    B = μ0 I/(4π) · (r1 × r2)(|r1| + |r2|) / (|r1||r2|(|r1||r2| + r1·r2)), r1 = a − p, r2 = b − p.
    """
    r1x, r1y = ax - px, ay - py
    r2x, r2y = bx - px, by - py
    n1 = np.sqrt(r1x * r1x + r1y * r1y)
    n2 = np.sqrt(r2x * r2x + r2y * r2y)
    denom = n1 * n2 * (n1 * n2 + r1x * r2x + r1y * r2y)
    if denom <= 0.0:
        return 0.0
    return 1e-7 * (r1x * r2y - r1y * r2x) * (n1 + n2) / denom


@njit(cache=True)
def _fill_self_field(xe, ye, nw, nl, out):
    """out[m, k] = B_z at the centre of cell m from a unit CCW filament on cell k's boundary [T/A]. Returns 0."""
    n = nw * nl
    for k in range(n):
        ik = k % nw
        jk = k // nw
        x0, x1 = xe[jk], xe[jk + 1]
        y0, y1 = ye[ik], ye[ik + 1]
        for m in range(n):
            px = 0.5 * (xe[m // nw] + xe[m // nw + 1])
            py = 0.5 * (ye[m % nw] + ye[m % nw + 1])
            out[m, k] = (
                _segment_bz(x0, y0, x1, y0, px, py)
                + _segment_bz(x1, y0, x1, y1, px, py)
                + _segment_bz(x1, y1, x0, y1, px, py)
                + _segment_bz(x0, y1, x0, y0, px, py)
            )
    return 0


@dataclass
class LoopSystem:
    """Everything about a grid that does not change in time: bars, C, L, self-field matrix, areas.

    grid : CouplingGrid
    bars : Bars
    incidence : (nb, N) sparse — I_b = C I
    inductance : (N, N) float — L = Cᵀ M C [H], dense SPD
    self_field : (N, N) float — B_z at cell centres per unit loop current [T/A]
    areas : (N,) float — loop areas S_k [m²]
    """

    grid: CouplingGrid
    bars: Bars
    incidence: sparse.csr_matrix
    inductance: np.ndarray
    self_field: np.ndarray
    areas: np.ndarray
    bar_average: sparse.csr_matrix = field(init=False)
    _inverse: np.ndarray | None = field(default=None, init=False, repr=False)

    def __post_init__(self):
        # bar values of a cell field: mean over the bar's (one or two) loops
        b = self.bars
        rows = np.repeat(np.arange(b.n_bars), 2)
        cols = b.loops.ravel()
        count = (b.loops >= 0).sum(axis=1)
        vals = np.repeat(1.0 / count, 2)
        keep = cols >= 0
        self.bar_average = sparse.csr_matrix(
            (vals[keep], (rows[keep], cols[keep])), shape=(b.n_bars, self.grid.n_cells)
        )

    @property
    def inverse_inductance(self) -> np.ndarray:
        """L⁻¹ [1/H], computed on first use and kept (used by the flux-conserving kmag response)."""
        if self._inverse is None:
            from scipy.linalg import cho_factor, cho_solve

            factor = cho_factor(self.inductance, lower=True, check_finite=False)
            self._inverse = cho_solve(factor, np.eye(self.grid.n_cells), check_finite=False)
        return self._inverse

    @property
    def memory_bytes(self) -> int:
        """Bytes held by the dense matrices (L, self-field and L⁻¹ once computed)."""
        total = self.inductance.nbytes + self.self_field.nbytes
        return total + (0 if self._inverse is None else self._inverse.nbytes)


def inductance_matrix(bars: Bars, incidence: sparse.csr_matrix, far: float = FAR_FIELD_RATIO) -> np.ndarray:
    """L = Cxᵀ Mx Cx + Cyᵀ My Cy [H] (dense, symmetric positive definite)."""
    cx, cy = incidence[: bars.n_x], incidence[bars.n_x :]
    mx = partial_inductance(bars.rect[: bars.n_x], far=far)
    ry = bars.rect[bars.n_x :][:, [2, 3, 0, 1]]  # y-bars: swap axes so their current runs along "x"
    my = partial_inductance(ry, far=far)
    lmat = np.asarray((cx.T @ (cx.T @ mx).T).T) + np.asarray((cy.T @ (cy.T @ my).T).T)
    return 0.5 * (lmat + lmat.T)


def self_field_matrix(grid: CouplingGrid) -> np.ndarray:
    """(N, N) B_z at each cell centre per unit loop current [T/A] (boundary filaments, Biot–Savart)."""
    out = np.empty((grid.n_cells, grid.n_cells))
    _fill_self_field(grid.x_edges(), grid.y_edges(), grid.nw, grid.nl, out)
    return out


_CACHE: dict[tuple, LoopSystem] = {}


def _key(grid: CouplingGrid) -> tuple:
    return (CACHE_VERSION, grid.nw, grid.nl, float(grid.length), float(grid.width), FAR_FIELD_RATIO)


def loop_system(grid: CouplingGrid, cache_dir: str | pathlib.Path | None = None) -> LoopSystem:
    """The :class:`LoopSystem` of ``grid``: from the in-process cache, else from ``cache_dir`` (``.npz``), else built.

    grid : CouplingGrid
    cache_dir : folder for an on-disk ``.npz`` cache of L and the self-field matrix, or None
    """
    key = _key(grid)
    if key in _CACHE:
        return _CACHE[key]
    bars = build_bars(grid)
    incidence = bars.incidence(grid.n_cells)
    path = None
    if cache_dir is not None:
        digest = hashlib.sha1(repr(key).encode()).hexdigest()[:12]
        path = pathlib.Path(cache_dir) / f"peec_L_{grid.label}_{digest}.npz"
    if path is not None and path.exists():
        with np.load(path) as data:
            lmat, bself = data["inductance"], data["self_field"]
    else:
        lmat = inductance_matrix(bars, incidence)
        bself = self_field_matrix(grid)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp.npz")
            np.savez(tmp, inductance=lmat, self_field=bself)
            tmp.replace(path)
    system = LoopSystem(grid, bars, incidence, lmat, bself, grid.cell_areas())
    _CACHE[key] = system
    return system


def meissner_scale(grid: CouplingGrid) -> float:
    """πa²/μ0 [m²/(H/m)]: the Meissner moment per unit length and tesla of a strip of half-width a.

    T2 of docs/theory/peec.md §5.
    """
    return np.pi * (0.5 * grid.width) ** 2 / MU0
