"""The seed's updated-Lagrangian SPH solid: Gray–Monaghan elastic dynamics with J2 radial return
[Gray2001; Libersky1993] (docs/theory/sph.md §3). An option for comparison with the paper's method; TLSPH
(:mod:`.tlsph`) is the default.

Per step, with neighbours rebuilt in the current configuration (support radius of the kernel):

- velocity gradient (∇v)_a = −Σ_b (m_b/ρ_b) v_ab ⊗ ∇_a W_ab; ε̇ = sym ∇v, Ω = skew ∇v;
- Hooke + Jaumann: dS/dt = 2G(ε̇ − ⅓ tr ε̇ I) + S Ωᵀ + Ω S (2G: the seed prints G, docs/design.md §1);
- continuity dρ_a/dt = Σ_b m_b v_ab · ∇_a W_ab; EOS p = c₀²(ρ − ρ₀), c₀² = K/ρ₀;
- momentum dv_a/dt = Σ_b m_b (σ_a/ρ_a² + σ_b/ρ_b² − Π_ab I + f_ab⁴ (R_a + R_b)) · ∇_a W_ab + g_a, σ = −pI + S;
- Monaghan viscosity Π_ab = (−α c̄ μ + β μ²)/ρ̄ for v_ab·x_ab < 0, μ = h v_ab·x_ab/(r² + 0.01h²);
- artificial stress [Monaghan2000]: R_a = −ε Σ_i max(σ'_i, 0)/ρ_a² e_i e_iᵀ over the principal stresses σ'_i,
  f_ab = W(r)/W(Δp), Δp = dx;
- optional XSPH: dx_a/dt = v_a + ε_x Σ_b (m_b/ρ̄_ab)(v_b − v_a) W_ab;
- radial return: S ← S σ_y/σ_eq where σ_eq = √(3/2 S:S) > σ_y.

Integrated with symplectic Euler (v, ρ, S kicked, then positions drifted with the new velocity), one
evaluation per step, Δt = C h/(c_P + max|v|), C = 0.25 default.

References
----------
[Gray2001] J. P. Gray, J. J. Monaghan, R. P. Swift, CMAME 190 (2001) 6641–6662.
[Libersky1993] L. D. Libersky, A. G. Petschek et al., J. Comput. Phys. 109 (1993) 67–75.
[Monaghan2000] J. J. Monaghan, J. Comput. Phys. 159 (2000) 290–311.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from ...common.errors import ModelInputError
from ...common.materials import TapeMaterial
from ..core.gradients import as3, pair_kernel
from ..core.kernels import get_kernel, kernel_w
from ..core.neighbours import find_neighbours


@njit(cache=True)
def _artificial_stress(sig, rho, eps, dim, out):
    """R = −ε Σ_i max(σ'_i, 0)/ρ² e_i e_iᵀ over the principal stresses of ``sig`` (3×3) [Pa·m⁶/kg²]."""
    out[:, :] = 0.0
    if eps == 0.0:
        return
    block = np.ascontiguousarray(sig[:dim, :dim])
    vals, vecs = np.linalg.eigh(block)
    for k in range(dim):
        if vals[k] > 0.0:
            c = -eps * vals[k] / (rho * rho)
            for i in range(dim):
                for j in range(dim):
                    out[i, j] += c * vecs[i, k] * vecs[j, k]


class GrayParameters(NamedTuple):
    """What :func:`_rates` reads of a :class:`GraySolid` besides its state: the masses, the clamps and the
    constants of the scheme (module docstring)."""

    mass: np.ndarray  # (N,) particle masses m [kg]
    fixed: np.ndarray  # (N,) bool, particles held still
    dim: int  # 2 or 3
    mu: float  # shear modulus G [Pa]
    c0sq: float  # c₀² = K/ρ₀ [m²/s²]
    rho0: float  # reference density ρ₀ [kg/m³]
    alpha: float  # artificial viscosity α [-]
    beta: float  # artificial viscosity β [-]
    c_sound: float  # c̄ in Π_ab: the P-wave speed c_P [m/s]
    h: float  # smoothing length [m]
    eps_as: float  # artificial stress ε [-]
    w_dp: float  # W(Δp) [1/m^dim]
    eps_xsph: float  # XSPH ε_x [-]


class Pairs(NamedTuple):
    """The neighbour pairs of the current configuration (rebuilt each step)."""

    nbr_ptr: np.ndarray  # (N + 1,) CSR row pointers
    nbr_idx: np.ndarray  # (nnz,) neighbours b of a
    w: np.ndarray  # (nnz,) W_ab [1/m^dim]
    gw: np.ndarray  # (nnz, 3) ∇_a W_ab [1/m^(dim+1)]


class Rates(NamedTuple):
    """What :func:`_rates` writes: the time derivatives of the state."""

    dvdt: np.ndarray  # (N, 3) dv/dt [m/s²]
    drhodt: np.ndarray  # (N,) dρ/dt [kg/(m³ s)]
    dsdt: np.ndarray  # (N, 3, 3) dS/dt [Pa/s]
    xsph: np.ndarray  # (N, 3) XSPH velocity correction [m/s]


@njit(cache=True, parallel=True)
def _rates(prm, x, v, rho, s_dev, pairs, out):
    """All time derivatives at the current state (gather over neighbours; race-free).

    prm, pairs, out : the fields of a :class:`GrayParameters`, a :class:`Pairs` and a :class:`Rates` (plain tuples:
    numba types a tuple of arrays in C, a NamedTuple in Python); x, v : (N, 3) positions [m] and velocities [m/s];
    rho : (N,) densities [kg/m³]; s_dev : (N, 3, 3) deviatoric stress S [Pa].
    """
    m, fixed, dim, mu, c0sq, rho0, alpha, beta, c_sound, h, eps_as, w_dp, eps_xsph = prm
    nbr_ptr, nbr_idx, w, gw = pairs
    dvdt, drhodt, dsdt, xsph = out
    n = x.shape[0]
    sig = np.empty((n, 3, 3))
    rart = np.zeros((n, 3, 3))
    for a in prange(n):
        p = c0sq * (rho[a] - rho0)
        for i in range(3):
            for j in range(3):
                sig[a, i, j] = s_dev[a, i, j] - (p if i == j else 0.0)
        _artificial_stress(sig[a], rho[a], eps_as, dim, rart[a])
    for a in prange(n):
        gradv = np.zeros((3, 3))
        acc = np.zeros(3)
        drho = 0.0
        xs = np.zeros(3)
        ra2 = 1.0 / (rho[a] * rho[a])
        for q in range(nbr_ptr[a], nbr_ptr[a + 1]):
            b = nbr_idx[q]
            vab0 = v[a, 0] - v[b, 0]
            vab1 = v[a, 1] - v[b, 1]
            vab2 = v[a, 2] - v[b, 2]
            g0, g1, g2 = gw[q, 0], gw[q, 1], gw[q, 2]
            vb = m[b] / rho[b]
            gradv[0, 0] -= vb * vab0 * g0
            gradv[0, 1] -= vb * vab0 * g1
            gradv[0, 2] -= vb * vab0 * g2
            gradv[1, 0] -= vb * vab1 * g0
            gradv[1, 1] -= vb * vab1 * g1
            gradv[1, 2] -= vb * vab1 * g2
            gradv[2, 0] -= vb * vab2 * g0
            gradv[2, 1] -= vb * vab2 * g1
            gradv[2, 2] -= vb * vab2 * g2
            drho += m[b] * (vab0 * g0 + vab1 * g1 + vab2 * g2)
            d0 = x[a, 0] - x[b, 0]
            d1 = x[a, 1] - x[b, 1]
            d2 = x[a, 2] - x[b, 2]
            vx = vab0 * d0 + vab1 * d1 + vab2 * d2
            pi_ab = 0.0
            if vx < 0.0:
                muab = h * vx / (d0 * d0 + d1 * d1 + d2 * d2 + 0.01 * h * h)
                pi_ab = (-alpha * c_sound * muab + beta * muab * muab) / (0.5 * (rho[a] + rho[b]))
            fab = 0.0
            if eps_as > 0.0:
                fab = (w[q] / w_dp) ** 4
            rb2 = 1.0 / (rho[b] * rho[b])
            for i in range(3):
                t = 0.0
                for j in range(3):
                    tij = sig[a, i, j] * ra2 + sig[b, i, j] * rb2 + fab * (rart[a, i, j] + rart[b, i, j])
                    if i == j:
                        tij -= pi_ab
                    t += tij * gw[q, j]
                acc[i] += m[b] * t
            if eps_xsph > 0.0:
                c = eps_xsph * m[b] / (0.5 * (rho[a] + rho[b])) * w[q]
                xs[0] -= c * vab0
                xs[1] -= c * vab1
                xs[2] -= c * vab2
        drhodt[a] = drho
        tr = gradv[0, 0] + gradv[1, 1] + gradv[2, 2]
        for i in range(3):
            dvdt[a, i] = 0.0 if fixed[a] else acc[i]
            xsph[a, i] = xs[i]
            for j in range(3):
                edot = 0.5 * (gradv[i, j] + gradv[j, i])
                dsdt[a, i, j] = 2.0 * mu * (edot - (tr / 3.0 if i == j else 0.0))
        # Jaumann terms S Ωᵀ + Ω S, Ω = ½(∇v − ∇vᵀ)
        for i in range(3):
            for j in range(3):
                jt = 0.0
                for k in range(3):
                    om_ik = 0.5 * (gradv[i, k] - gradv[k, i])
                    om_jk = 0.5 * (gradv[j, k] - gradv[k, j])
                    jt += s_dev[a, i, k] * om_jk + om_ik * s_dev[a, k, j]
                dsdt[a, i, j] += jt
        if dim < 3:  # plane strain: no out-of-plane velocity gradient, S33 follows from the in-plane rates
            dvdt[a, 2] = 0.0
            xsph[a, 2] = 0.0


@njit(cache=True, parallel=True)
def _return_map(s_dev, sigma_y):
    for a in prange(s_dev.shape[0]):
        acc = 0.0
        for i in range(3):
            for j in range(3):
                acc += s_dev[a, i, j] * s_dev[a, i, j]
        q = math.sqrt(1.5 * acc)
        if q > sigma_y:
            s_dev[a] *= sigma_y / q


class GraySolid:
    """Updated-Lagrangian Gray–Monaghan SPH solid (module docstring), plane strain in 2-D.

    Explicit only, by its own :meth:`step`: its density and stress are integrated rates, not functions of the
    positions, so it is no :class:`..solvers.problem.MechanicalProblem` (that module's docstring says why).

    Parameters
    ----------
    x : (N, dim) float — initial positions [m]; spacing : float — dx [m]
    material : TapeMaterial; h : smoothing length [m] (default 1.3 dx)
    kernel : "wendland_c2" or "quintic"; alpha, beta : artificial viscosity [-] (PySPH: 1, 1)
    artificial_stress : ε [-] (0.3); xsph : ε_x [-] (0.5); fixed : (N,) bool — particles held still (clamps)
    """

    def __init__(self, x, spacing: float, material: TapeMaterial, *, h: float | None = None, kernel="wendland_c2",
                 alpha: float = 1.0, beta: float = 1.0, artificial_stress: float = 0.3, xsph: float = 0.5,
                 fixed=None):  # fmt: skip
        x = np.asarray(x, dtype=float)
        if x.ndim != 2 or x.shape[1] not in (2, 3):
            raise ModelInputError(f"x must have shape (N, 2) or (N, 3), got {x.shape}")
        if not spacing > 0:
            raise ModelInputError(f"spacing must be positive [m], got {spacing!r}")
        for name, val in (("alpha", alpha), ("beta", beta), ("artificial_stress", artificial_stress), ("xsph", xsph)):
            if not (val >= 0 and np.isfinite(val)):
                raise ModelInputError(f"{name} must be a non-negative number, got {val!r}")
        self.dim = x.shape[1]
        self.n = x.shape[0]
        self.spacing = float(spacing)
        self.h = 1.3 * spacing if h is None else float(h)
        self.kernel = get_kernel(kernel)
        self.material = material
        self.alpha, self.beta, self.eps_as, self.eps_xsph = float(alpha), float(beta), float(artificial_stress), xsph
        self.x = as3(x)
        self.v = np.zeros((self.n, 3))
        self.rho = np.full(self.n, material.density)
        self.mass = material.density * spacing**self.dim * np.ones(self.n)
        self.s_dev = np.zeros((self.n, 3, 3))
        self.fixed = np.zeros(self.n, dtype=bool) if fixed is None else np.asarray(fixed, dtype=bool).copy()
        if self.fixed.shape != (self.n,):
            raise ModelInputError(f"fixed must be an (N,) mask, got shape {self.fixed.shape}")
        self.t = 0.0
        self._c0sq = material.bulk_modulus / material.density
        k, g = material.bulk_modulus, material.shear_modulus
        self.c_p = math.sqrt((k + 4.0 * g / 3.0) / material.density)
        self._w_dp = float(kernel_w(self.kernel.kind, self.spacing, self.h, self.dim))

    def critical_dt(self, cfl: float = 0.25) -> float:
        """Δt = C h/(c_P + max|v|) [s] (docs/theory/sph.md §3)."""
        return cfl * self.h / (self.c_p + float(np.sqrt((self.v**2).sum(axis=1)).max()))

    def rates(self):
        """(dv/dt, dρ/dt, dS/dt, XSPH correction) at the current state."""
        nb = find_neighbours(self.x[:, : self.dim], self.kernel.support(self.h))
        w, gw = pair_kernel(self.x[:, : self.dim], nb, self.h, self.kernel, self.dim)
        dvdt = np.empty((self.n, 3))
        drho = np.empty(self.n)
        dsdt = np.empty((self.n, 3, 3))
        xs = np.empty((self.n, 3))
        m = self.material
        prm = GrayParameters(self.mass, self.fixed, self.dim, m.shear_modulus, self._c0sq, m.density, self.alpha,
                             self.beta, self.c_p, self.h, self.eps_as, self._w_dp, float(self.eps_xsph))  # fmt: skip
        pairs, out = (nb.nbr_ptr, nb.nbr_idx, w, gw), (dvdt, drho, dsdt, xs)  # a Pairs, a Rates (plain tuples)
        _rates(tuple(prm), self.x, self.v, self.rho, self.s_dev, pairs, out)
        return dvdt, drho, dsdt, xs

    def step(self, dt: float):
        """One symplectic-Euler step of ``dt`` [s]; raises ``ModelInputError`` if the state turns non-finite."""
        dvdt, drho, dsdt, xs = self.rates()
        self.v += dt * dvdt
        self.v[self.fixed] = 0.0
        self.rho += dt * drho
        self.s_dev += dt * dsdt
        _return_map(self.s_dev, self.material.yield_stress)
        move = self.v + xs
        move[self.fixed] = 0.0
        self.x += dt * move
        self.t += dt
        if not (np.all(np.isfinite(self.x)) and np.all(self.rho > 0)):
            raise ModelInputError(f"Gray SPH state became invalid at t = {self.t:.6g} s: reduce the time step")

    def kinetic_energy(self) -> float:
        """½ Σ m v² [J]."""
        return float(0.5 * np.sum(self.mass[:, None] * self.v**2))
