"""The coupling grid of docs/design.md §3.1.

The PEEC cell grid in the tape's *reference* (undeformed) plane: ``nw`` cells across the width (y) ×
``nl`` cells along the length (x), ``N = nw·nl`` cells ("minor loops"). Cell ``k = j·nw + i`` with ``i``
the index across the width and ``j`` along the length, **0-based here**; the FMUs add 1 for the
FMI variable names (``theta[k+1]``).

Reference frame (SI, metres): x ∈ [0, length] along the tape axis, y ∈ [−width/2, width/2] across the
width, z = 0 the tape's mid-plane. The tape axis (rotation axis of θ) is the line y = z = 0.

>>> g = CouplingGrid(nw=10, nl=45, length=45e-3, width=4e-3)
>>> g.n_cells, int(g.cell_index(i=3, j=2))
(450, 23)
>>> float(round(g.cell_areas().sum() * 1e6, 9))  # mm², the tape's area
180.0
>>> parse_grid("10x45")
(10, 45)
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

_SPELLING = re.compile(r"^\s*(\d+)\s*[xX]\s*(\d+)\s*$")


def parse_grid(text: str) -> tuple[int, int]:
    """(nw, nl) from the spelling ``"NWxNL"`` of the CLI, the scenarios and the FMU names (e.g. ``"10x45"``).

    The one parser of that spelling; ``ValueError`` saying how to write it, or that a count is zero.
    """
    match = _SPELLING.match(text) if isinstance(text, str) else None
    if match is None:
        raise ValueError(f"grid must be written NWxNL (e.g. '10x45'), got {text!r}")
    nw, nl = int(match.group(1)), int(match.group(2))
    if nw < 1 or nl < 1:
        raise ValueError(f"grid {nw}x{nl}: both cell counts must be ≥ 1")
    return nw, nl


@dataclass(frozen=True)
class CouplingGrid:
    """Uniform nw × nl cell grid on the reference tape plane.

    Parameters
    ----------
    nw : int — cells across the width (y)
    nl : int — cells along the length (x)
    length : float — tape length along x [m]
    width : float — tape width along y [m]
    """

    nw: int
    nl: int
    length: float
    width: float

    def __post_init__(self):
        if int(self.nw) != self.nw or self.nw < 1:
            raise ValueError(f"nw must be a positive integer, got {self.nw!r}")
        if int(self.nl) != self.nl or self.nl < 1:
            raise ValueError(f"nl must be a positive integer, got {self.nl!r}")
        if not (self.length > 0 and np.isfinite(self.length)):
            raise ValueError(f"length must be a positive length in metres, got {self.length!r}")
        if not (self.width > 0 and np.isfinite(self.width)):
            raise ValueError(f"width must be a positive length in metres, got {self.width!r}")

    @classmethod
    def parse(cls, text: str, length: float, width: float) -> CouplingGrid:
        """Build a grid from ``"NWxNL"`` (e.g. ``"10x45"``, :func:`parse_grid`), the spelling of the CLI and
        scenarios."""
        nw, nl = parse_grid(text)
        return cls(nw=nw, nl=nl, length=length, width=width)

    @property
    def n_cells(self) -> int:
        """Number of cells N = nw·nl."""
        return self.nw * self.nl

    @property
    def hx(self) -> float:
        """Cell size along the length [m]."""
        return self.length / self.nl

    @property
    def hy(self) -> float:
        """Cell size across the width [m]."""
        return self.width / self.nw

    @property
    def label(self) -> str:
        """``"NWxNL"``, used to name and cache FMUs built for this grid."""
        return f"{self.nw}x{self.nl}"

    def cell_index(self, i, j):
        """0-based cell index k = j·nw + i (i across, j along)."""
        return np.asarray(j) * self.nw + np.asarray(i)

    def cell_ij(self, k):
        """Inverse of :meth:`cell_index`: (i, j) of cell k."""
        k = np.asarray(k)
        return k % self.nw, k // self.nw

    def x_edges(self) -> np.ndarray:
        """(nl+1,) cell boundaries along the length [m]."""
        return np.linspace(0.0, self.length, self.nl + 1)

    def y_edges(self) -> np.ndarray:
        """(nw+1,) cell boundaries across the width [m], centred on the tape axis."""
        return np.linspace(-0.5 * self.width, 0.5 * self.width, self.nw + 1)

    def centroids(self) -> np.ndarray:
        """(N, 2) cell centroids (x, y) [m] in cell order k."""
        xe, ye = self.x_edges(), self.y_edges()
        xc = 0.5 * (xe[1:] + xe[:-1])
        yc = 0.5 * (ye[1:] + ye[:-1])
        xx, yy = np.meshgrid(xc, yc, indexing="ij")  # (nl, nw): row j, column i → k = j·nw + i
        return np.column_stack([xx.ravel(), yy.ravel()])

    def cell_areas(self) -> np.ndarray:
        """(N,) cell areas [m²] (uniform grid)."""
        return np.full(self.n_cells, self.hx * self.hy)

    def locate(self, x, y) -> np.ndarray:
        """0-based cell index of reference points (x, y) [m]; points on the outer boundary belong
        to the adjacent cell. Raises ``ValueError`` for points outside the tape."""
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        tol = 1e-12 * max(self.length, self.width)
        outside = (x < -tol) | (x > self.length + tol) | (np.abs(y) > 0.5 * self.width + tol)
        if np.any(outside):
            raise ValueError(f"{int(outside.sum())} point(s) lie outside the {self.length} m × {self.width} m tape")
        j = np.clip(np.floor(x / self.hx).astype(np.int64), 0, self.nl - 1)
        i = np.clip(np.floor((y + 0.5 * self.width) / self.hy).astype(np.int64), 0, self.nw - 1)
        return self.cell_index(i, j)
