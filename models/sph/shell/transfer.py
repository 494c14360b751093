"""Coupling-grid cells ↔ particles (docs/design.md §3, docs/theory/sph.md §4.3).

- Membership: particle a belongs to the cell of the coupling grid that contains its *reference* (x, y).
- Spreading: a cell force F_k [N] (optionally with a moment M_k [N·m] about the cell's material centroid) is
  shared over the cell's particles in proportion to mass,
  f_a = (m_a/M) F_k + m_a ω × (x_a − c_k), with ω = J⁻¹ M_k, J = Σ m_a (|r_a|² I − r_a ⊗ r_a),
  so that Σ f_a = F_k and Σ (x_a − c_k) × f_a = M_k: force and torque are conserved exactly (c_k = mass
  centroid of the cell at the positions given). Without M_k the cell force acts at c_k.
- Rotation: θ_k about the x axis is the least-squares rotation in the y–z plane of the cell's material from
  reference p_a to current q_a (both relative to their mass centroids): it minimises Σ m_a |R(θ) p_a − q_a|²,
  θ = atan2(Σ m_a p_a × q_a, Σ m_a p_a · q_a) (2-D Procrustes / Kabsch). A rigid rotation θ₀ with
  |θ₀| < π returns θ₀ exactly (:meth:`CellMap.rotations`).
- Rotation of a shell's cell (:class:`CellAngles`, the θ_k of the tape's coupling): the least-squares rotation about x
  of the cell's material from the reference to the current configuration, measured in the y–z plane from the
  mid-surface points *and* the directors (each particle stands for a patch of width h_y whose own rotation is its
  director's):

      θ_k = atan2(S_x, S_d),  S_x = Σ A_p [a_p z_p − ℓ² d_y,p],  S_d = Σ A_p [a_p y_p + ℓ² d_z,p],

  a_p = Y_p − Ȳ_k the reference offset from the cell's centroid, ℓ² = h_y²/12. A rigid rotation θ₀ (|θ₀| < π)
  gives θ_k = θ₀ exactly, and S_x, S_d are linear in (x, d), which makes the torsional spring's tangent simple.

>>> import numpy as np
>>> from rebcosim.models.common import CouplingGrid
>>> g = CouplingGrid(nw=1, nl=1, length=1.0, width=2.0)
>>> xr = np.array([[0.5, -0.5, 0.0], [0.5, 0.5, 0.0]])
>>> c = np.cos(0.3); s = np.sin(0.3)
>>> xc = xr @ np.array([[1, 0, 0], [0, c, s], [0, -s, c]])  # rows rotated by +0.3 rad about x
>>> cells = CellMap(g, xr, np.ones(2))
>>> round(float(cells.rotations(xc)[0]), 12)
0.3
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ...common.errors import ModelInputError
from ...common.grid import CouplingGrid


def cell_membership(grid: CouplingGrid, x_ref) -> np.ndarray:
    """(N,) 0-based cell index of each particle from its reference position (x, y) [m] (z ignored)."""
    x_ref = np.asarray(x_ref, dtype=float)
    if x_ref.ndim != 2 or x_ref.shape[1] < 2:
        raise ModelInputError(f"reference positions must have shape (N, 2) or (N, 3), got {x_ref.shape}")
    return np.asarray(grid.locate(x_ref[:, 0], x_ref[:, 1]), dtype=np.int64)


class CellMap:
    """Mapping between the cells of a coupling grid and the particles carrying their material.

    Parameters
    ----------
    grid : CouplingGrid — the coupling grid (reference plane, x along the length, y across the width)
    x_ref : (N, 2 or 3) float — reference particle positions [m]
    mass : (N,) float — particle masses [kg] (any positive weights: volumes work the same)
    cell_of : (N,) int, optional — membership, if not from the grid (−1: particle in no cell)

    Raises ``ModelInputError`` if a cell holds no particle.
    """

    def __init__(self, grid: CouplingGrid, x_ref, mass, cell_of=None):
        x_ref = np.asarray(x_ref, dtype=float)
        mass = np.asarray(mass, dtype=float)
        if mass.shape != (x_ref.shape[0],):
            raise ModelInputError(f"mass must have shape ({x_ref.shape[0]},), got {mass.shape}")
        if np.any(~(mass > 0)):
            raise ModelInputError("mass must be positive for every particle")
        self.grid = grid
        self.n_cells = grid.n_cells
        self.cell_of = cell_membership(grid, x_ref) if cell_of is None else np.asarray(cell_of, dtype=np.int64)
        if self.cell_of.shape != mass.shape:
            raise ModelInputError(f"cell_of must have shape {mass.shape}, got {self.cell_of.shape}")
        self.x_ref = _as3(x_ref)
        self.mass = mass
        inside = self.cell_of >= 0
        self._inside = inside
        self.cell_mass = np.bincount(self.cell_of[inside], weights=mass[inside], minlength=self.n_cells)
        empty = np.flatnonzero(self.cell_mass <= 0)
        if empty.size:
            raise ModelInputError(
                f"{empty.size} coupling cell(s) hold no particle (first: k = {int(empty[0])}); "
                f"refine the particle spacing or coarsen the grid {grid.label}"
            )
        self._p_ref = self._relative(self.x_ref)

    def _centroids(self, x3):
        c = np.zeros((self.n_cells, 3))
        k, m = self.cell_of[self._inside], self.mass[self._inside]
        for d in range(3):
            c[:, d] = np.bincount(k, weights=m * x3[self._inside, d], minlength=self.n_cells)
        return c / self.cell_mass[:, None]

    def _relative(self, x3):
        r = np.zeros_like(x3)
        c = self._centroids(x3)
        r[self._inside] = x3[self._inside] - c[self.cell_of[self._inside]]
        return r

    def centroids(self, x) -> np.ndarray:
        """(n_cells, 3) mass centroid of each cell's material at positions x (N, 2 or 3) [m]."""
        return self._centroids(_as3(np.asarray(x, dtype=float)))

    def spread(self, forces, x=None, moments=None) -> np.ndarray:
        """Particle forces (N, 3) [N] from cell forces (n_cells, 3) [N] (and moments (n_cells, 3) [N·m]).

        x : (N, 2 or 3) current positions [m] giving the lever arms (default: reference positions); only
        needed with ``moments``. Particles outside every cell get zero force.
        """
        forces = np.asarray(forces, dtype=float)
        if forces.shape != (self.n_cells, 3):
            raise ModelInputError(f"cell forces must have shape ({self.n_cells}, 3), got {forces.shape}")
        f = np.zeros((self.mass.shape[0], 3))
        k = self.cell_of[self._inside]
        share = self.mass[self._inside] / self.cell_mass[k]
        f[self._inside] = share[:, None] * forces[k]
        if moments is not None:
            moments = np.asarray(moments, dtype=float)
            if moments.shape != (self.n_cells, 3):
                raise ModelInputError(f"cell moments must have shape ({self.n_cells}, 3), got {moments.shape}")
            x3 = self.x_ref if x is None else _as3(np.asarray(x, dtype=float))
            r = self._relative(x3)[self._inside]
            m = self.mass[self._inside]
            inertia = np.zeros((self.n_cells, 3, 3))
            rr = np.einsum("n,ni,nj->nij", m, r, r)
            r2 = np.einsum("n,ni,ni->n", m, r, r)
            for i in range(3):
                inertia[:, i, i] += np.bincount(k, weights=r2, minlength=self.n_cells)
                for j in range(3):
                    inertia[:, i, j] -= np.bincount(k, weights=rr[:, i, j], minlength=self.n_cells)
            omega = np.stack([np.linalg.lstsq(inertia[c], moments[c], rcond=1e-12)[0] for c in range(self.n_cells)])
            resid = np.einsum("kij,kj->ki", inertia, omega) - moments
            if np.any(np.abs(resid) > 1e-9 * (np.abs(moments).max() + 1e-300)):
                bad = int(np.argmax(np.abs(resid).max(axis=1)))
                raise ModelInputError(
                    f"cell k = {bad}: its particles are collinear with the moment's axis, so the moment "
                    f"{moments[bad].tolist()} N·m cannot be carried by forces on them"
                )
            f[self._inside] += m[:, None] * np.cross(omega[k], r)
        return f

    def rotations(self, x) -> np.ndarray:
        """(n_cells,) least-squares rotation θ_k about x [rad] of each cell's material, positions x (N, 3) [m]."""
        q = self._relative(_as3(np.asarray(x, dtype=float)))[self._inside]
        p = self._p_ref[self._inside]
        k = self.cell_of[self._inside]
        m = self.mass[self._inside]
        cross = np.bincount(k, weights=m * (p[:, 1] * q[:, 2] - p[:, 2] * q[:, 1]), minlength=self.n_cells)
        dot = np.bincount(k, weights=m * (p[:, 1] * q[:, 1] + p[:, 2] * q[:, 2]), minlength=self.n_cells)
        spread = np.bincount(k, weights=m * (p[:, 1] ** 2 + p[:, 2] ** 2), minlength=self.n_cells)
        flat = np.flatnonzero(spread <= 0)
        if flat.size:
            raise ModelInputError(
                f"{flat.size} cell(s) have all particles on one line along x (first: k = {int(flat[0])}): "
                "their rotation about x is undefined"
            )
        return np.arctan2(cross, dot)


def _as3(x):
    if x.ndim != 2 or x.shape[1] not in (2, 3):
        raise ModelInputError(f"positions must have shape (N, 2) or (N, 3), got {x.shape}")
    if x.shape[1] == 3:
        return x
    return np.column_stack([x, np.zeros(x.shape[0])])


class CellAngles:
    """θ per coupling cell of a shell from mid-surface points and directors (module docstring) and its Jacobian."""

    def __init__(self, grid: CouplingGrid, X, area, hy: float):
        self.cells = CellMap(grid, X, area)
        k = self.cells.cell_of
        n = X.shape[0]
        w = area
        ybar = np.bincount(k, weights=w * X[:, 1], minlength=grid.n_cells) / self.cells.cell_mass
        a = X[:, 1] - ybar[k]
        ell2 = hy * hy / 12.0
        p = np.arange(n)
        # S = J·(u, w) + S_ref: the reference part of S_d is Σ A (a Y + ℓ²) (S_x has none)
        self.sd_ref = np.bincount(k, weights=w * (a * X[:, 1] + ell2), minlength=grid.n_cells)
        rows = np.concatenate([k, k])
        self.jx = sp.csr_matrix(
            (np.concatenate([w * a, -w * ell2]), (rows, np.concatenate([6 * p + 2, 6 * p + 4]))),
            shape=(grid.n_cells, 6 * n),
        )
        self.jd = sp.csr_matrix(
            (np.concatenate([w * a, w * ell2]), (rows, np.concatenate([6 * p + 1, 6 * p + 5]))),
            shape=(grid.n_cells, 6 * n),
        )

    def sums(self, u, w):
        """(S_x, S_d) (N,) [m⁴] at displacements u (n, 3) [m] and director changes w = d − ẑ (n, 3)."""
        v = np.column_stack([u, w]).ravel()
        return self.jx @ v, self.jd @ v + self.sd_ref

    def theta(self, u, w):
        """(N,) θ_k [rad]."""
        sx, sd = self.sums(u, w)
        return np.arctan2(sx, sd)

    def jacobian(self, u, w):
        """(θ (N,), ∂θ/∂(u, w) as a sparse (N, 6n) matrix)."""
        sx, sd = self.sums(u, w)
        rho2 = sx * sx + sd * sd
        jt = sp.diags(sd / rho2) @ self.jx - sp.diags(sx / rho2) @ self.jd
        return np.arctan2(sx, sd), jt.tocsr()
