"""Boundary conditions on particle DOFs: fixed particles (clips), prescribed displacements, external forces.

A :class:`Boundary` holds, per particle and DOF component (``dofs_per_node`` = dim for the solid, more for
a shell):

- ``fixed`` (N, k) bool — constrained DOFs (a clip fixes every DOF of the clipped particles);
- ``value`` (N, k) float — the prescribed displacement of constrained DOFs [m] (or rotation [rad]);
- ``force`` (N, k) float — external force on free DOFs [N] (or moment [N·m]).

Solvers scale ``value`` and ``force`` by a load factor λ(t) when given one (a ramp), and report reactions
on the constrained DOFs. Free surfaces need nothing: the TLSPH force is a weak form, so traction-free is
natural (docs/theory/sph.md §2.5).

>>> import numpy as np
>>> bc = Boundary(4, 2)
>>> bc.fix(np.array([0, 1]))
>>> bc.prescribe(np.array([3]), [1e-3], components=[0])
>>> bc.free_dofs().tolist()
[4, 5, 7]
"""

from __future__ import annotations

import numpy as np

from ...common.errors import ModelInputError


class Boundary:
    """Constraints and loads on N particles × k DOF components (module docstring).

    n : int — number of particles; dofs_per_node : int — DOF components per particle
    """

    def __init__(self, n: int, dofs_per_node: int):
        if n < 1 or dofs_per_node < 1:
            raise ModelInputError(f"Boundary needs n ≥ 1 and dofs_per_node ≥ 1, got {n}, {dofs_per_node}")
        self.n = int(n)
        self.k = int(dofs_per_node)
        self.fixed = np.zeros((self.n, self.k), dtype=bool)
        self.value = np.zeros((self.n, self.k))
        self.force = np.zeros((self.n, self.k))

    def _select(self, particles, components):
        idx = np.asarray(particles)
        if idx.dtype == bool:
            if idx.shape != (self.n,):
                raise ModelInputError(f"particle mask must have shape ({self.n},), got {idx.shape}")
            idx = np.flatnonzero(idx)
        idx = idx.astype(np.int64).ravel()
        if idx.size and (idx.min() < 0 or idx.max() >= self.n):
            raise ModelInputError(f"particle indices must be in [0, {self.n}), got range [{idx.min()}, {idx.max()}]")
        comps = np.arange(self.k) if components is None else np.asarray(components, dtype=np.int64).ravel()
        if comps.size and (comps.min() < 0 or comps.max() >= self.k):
            raise ModelInputError(f"components must be in [0, {self.k}), got {comps.tolist()}")
        return idx, comps

    def fix(self, particles, components=None):
        """Clamp the given particles (index array or (N,) mask): their DOFs (default all) stay at 0."""
        self.prescribe(particles, 0.0, components)

    def prescribe(self, particles, values, components=None):
        """Prescribe displacement ``values`` [m] (broadcast to (len(particles), len(components)))."""
        idx, comps = self._select(particles, components)
        vals = np.broadcast_to(np.asarray(values, dtype=float), (idx.size, comps.size))
        self.fixed[np.ix_(idx, comps)] = True
        self.value[np.ix_(idx, comps)] = vals

    def add_force(self, particles, forces, components=None):
        """Add external ``forces`` [N] (broadcast to (len(particles), len(components)))."""
        idx, comps = self._select(particles, components)
        vals = np.broadcast_to(np.asarray(forces, dtype=float), (idx.size, comps.size))
        np.add.at(self.force, (idx[:, None], comps[None, :]), vals)

    def set_forces(self, forces):
        """Replace all external forces by ``forces`` (N, k) [N]."""
        forces = np.asarray(forces, dtype=float)
        if forces.shape != (self.n, self.k):
            raise ModelInputError(f"forces must have shape ({self.n}, {self.k}), got {forces.shape}")
        self.force[...] = forces

    def free_dofs(self) -> np.ndarray:
        """Flat indices of the unconstrained DOFs."""
        return np.flatnonzero(~self.fixed.ravel())

    def fixed_dofs(self) -> np.ndarray:
        """Flat indices of the constrained DOFs."""
        return np.flatnonzero(self.fixed.ravel())

    def copy(self) -> Boundary:
        other = Boundary(self.n, self.k)
        other.fixed[...] = self.fixed
        other.value[...] = self.value
        other.force[...] = self.force
        return other
