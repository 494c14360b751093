"""Total-Lagrangian SPH (TLSPH) continuum solid in 1, 2 or 3 dimensions (docs/theory/sph.md §2).

Reference positions X, volumes V (areas in 2-D, times ``depth`` for mass and force), neighbours found once.
With ∇W_ab = ∇_a W(X_a − X_b) and the Bonet–Lok matrices L_a (:mod:`..core.gradients`):

    F_a = I + [Σ_b V_b (u_b − u_a) ⊗ ∇W_ab] L_aᵀ                                   (deformation gradient)
    f_a = V_a Σ_b V_b (P_a L_a + P_b L_b) ∇W_ab  + f_a^hg                          (internal force)

The internal force is −∂Π/∂u_a of the discrete energy Π = Σ_a V_a ψ(F_a) [Vidal2007; Ganzenmueller2015],
plus the hourglass penalty f^hg of :mod:`.hourglass`. Stress (``stress=``):

- ``"linear"``: small strain, ε = sym(F) − I, P = σ = C:(ε − ε_p). Exact patch test; not rotation-invariant.
- ``"svk"``: St-Venant–Kirchhoff, E = ½(FᵀF − I), S = C:(E − E_p), P = F S. A rigid rotation gives zero
  stress; with plasticity it is the small-strain, large-rotation J2 model (return map on S).

C is isotropic Hooke with 2G (docs/design.md §1); J2 perfect plasticity by radial return (:mod:`..core.plasticity`).
In 2-D, ``plane="strain"`` (ε33 = 0, 3-D return) or ``plane="stress"`` (σ33 = 0, plane-stress return).
Every vector and tensor is stored with 3 components (unused ones zero / identity).

The model offers the generic interface the solvers use (:mod:`..solvers`): ``q`` (displacement DOFs,
flat), ``v`` (velocities), ``dof_mass()``, ``internal_forces(q)`` (trial plastic state), ``tangent(q)``
(the consistent ∂f/∂q of :mod:`.tangent`), ``commit()``, ``critical_dt(cfl)``, ``energy()``,
``block_pattern()``, ``get_state()/set_state()``.

References
----------
[Vidal2007] Y. Vidal, J. Bonet, A. Huerta, IJNME 69 (2007) 2687–2710.
[Ganzenmueller2015] G. C. Ganzenmüller, CMAME 286 (2015) 87–106.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np
import scipy.sparse as sp
from numba import njit, prange

from ...common.errors import ModelInputError
from ...common.materials import TapeMaterial
from ..core.gradients import as3, correction_matrices, pair_kernel
from ..core.kernels import get_kernel
from ..core.neighbours import Neighbours, find_neighbours
from ..core.parallel import parallel_and_serial
from ..core.plasticity import return_map_3d, return_map_plane_stress
from .hourglass import hourglass_pair
from .tangent import (
    TangentStencil,
    _assemble_pass,
    _diag_block_pass,
    _jv_pass,
    _material_tangent_pass,
    material_voigt_maps,
    stencil_weights,
)

LINEAR = 0
SVK = 1
_STRESS = {"linear": LINEAR, "svk": SVK}

OK = 0
INVERTED = 1  # det F ≤ 0 at a particle
NONFINITE = 2  # NaN or inf in the deformation gradient
RETURN_FAILED = 3  # plane-stress return mapping did not converge


@njit(cache=True)
def _matmul3(a, b, out):
    """out = a b for 3×3 arrays (no BLAS call for tiny matrices)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = a[i, 0] * b[0, j] + a[i, 1] * b[1, j] + a[i, 2] * b[2, j]


@njit(cache=True)
def _pk1(hg, eps_p_old, mode, plane_stress, lam, mu, young, nu, sigma_y, p_out, sig_out, eps_p_out, work):
    """PK1 stress P, Cauchy σ and updated ε_p at one point from the displacement gradient H = F − I.

    Returns (Δε̄_p, ψ elastic energy density [J/m³], status). Strains are formed from H, not F, so a
    strain of 1e-9 keeps its digits: ε = sym H (linear), E = ½(H + Hᵀ + HᵀH) (SVK). ``work`` is (≥3, 3, 3)
    scratch space, so the per-particle call allocates nothing in 3-D.
    """
    e = work[0]
    for i in range(3):
        for j in range(3):
            e[i, j] = 0.5 * (hg[i, j] + hg[j, i])
            if mode == SVK:
                e[i, j] += 0.5 * (hg[0, i] * hg[0, j] + hg[1, i] * hg[1, j] + hg[2, i] * hg[2, j])
    s = work[1]
    s[:, :] = 0.0
    status = OK
    if not plane_stress:
        dep = return_map_3d(e, eps_p_old, lam, mu, sigma_y, s, eps_p_out)
    else:
        ev = np.array([e[0, 0], e[1, 1], 2.0 * e[0, 1]])
        pv = np.array([eps_p_old[0, 0], eps_p_old[1, 1], 2.0 * eps_p_old[0, 1]])
        sv = np.empty(3)
        pn = np.empty(3)
        dep, _dg, st = return_map_plane_stress(ev, pv, young, nu, sigma_y, sv, pn)
        if st != 0:
            status = RETURN_FAILED
        s[0, 0] = sv[0]
        s[1, 1] = sv[1]
        s[0, 1] = sv[2]
        s[1, 0] = sv[2]
        eps_p_out[:, :] = 0.0
        eps_p_out[0, 0] = pn[0]
        eps_p_out[1, 1] = pn[1]
        eps_p_out[0, 1] = 0.5 * pn[2]
        eps_p_out[1, 0] = 0.5 * pn[2]
        eps_p_out[2, 2] = -(pn[0] + pn[1])  # isochoric plastic flow (record only; σ33 = 0)
    psi = 0.0
    for i in range(3):
        for j in range(3):
            if plane_stress and (i == 2 or j == 2):
                continue
            psi += 0.5 * s[i, j] * (e[i, j] - eps_p_out[i, j])
    if mode == LINEAR:
        p_out[:, :] = s
        sig_out[:, :] = s
    else:
        f = work[2]
        for i in range(3):
            for j in range(3):
                f[i, j] = hg[i, j] + (1.0 if i == j else 0.0)
        _matmul3(f, s, p_out)
        det = (
            f[0, 0] * (f[1, 1] * f[2, 2] - f[1, 2] * f[2, 1])
            - f[0, 1] * (f[1, 0] * f[2, 2] - f[1, 2] * f[2, 0])
            + f[0, 2] * (f[1, 0] * f[2, 1] - f[1, 1] * f[2, 0])
        )
        for i in range(3):
            for j in range(3):
                sig_out[i, j] = (p_out[i, 0] * f[j, 0] + p_out[i, 1] * f[j, 1] + p_out[i, 2] * f[j, 2]) / det
    return dep, psi, status


class SolidStencil(NamedTuple):
    """What the force kernels read of a TLSPH discretisation: fixed once it is built.

    x3 : (N, 3) reference positions X [m]; vol : (N,) volumes V [m^dim]
    nbr_ptr, nbr_idx : CSR neighbour lists (pair p of particle a: nbr_ptr[a] ≤ p < nbr_ptr[a + 1])
    gradw : (nnz, 3) ∇_a W(X_a − X_b) [1/m^(dim+1)]; lmat : (N, 3, 3) Bonet–Lok matrices L_a [-]
    whg : (nnz,) W_ab/|X_ab|² [1/m^(dim+2)], for the hourglass term
    """

    x3: np.ndarray
    vol: np.ndarray
    nbr_ptr: np.ndarray
    nbr_idx: np.ndarray
    gradw: np.ndarray
    lmat: np.ndarray
    whg: np.ndarray


class SolidMaterial(NamedTuple):
    """The constitutive parameters the stress and material-tangent kernels read (fixed for a body)."""

    mode: int  # LINEAR or SVK
    plane_stress: bool  # σ33 = 0 (2-D plane stress, 1-D) instead of the 3-D return
    lam: float  # Lamé λ [Pa]
    mu: float  # shear modulus G [Pa]
    young: float  # E [Pa]
    nu: float  # Poisson's ratio [-]
    sigma_y: float  # yield stress [Pa] (inf: elastic)


class TrialState(NamedTuple):
    """What the stress pass writes per particle: the trial state of one evaluation (N particles)."""

    hgrad: np.ndarray  # (N, 3, 3) displacement gradient H = F − I [-]
    pl: np.ndarray  # (N, 3, 3) P_a L_a [Pa]
    sig: np.ndarray  # (N, 3, 3) Cauchy stress σ [Pa]
    eps_p_new: np.ndarray  # (N, 3, 3) trial plastic strain ε_p [-]
    dep: np.ndarray  # (N,) equivalent plastic strain increment Δε̄_p [-]
    psi: np.ndarray  # (N,) elastic energy density ψ [J/m³]
    status: np.ndarray  # (N,) int64: OK, INVERTED, NONFINITE or RETURN_FAILED


@njit(cache=True)
def _stress_rows(a0, a1, st, mt, u3, eps_p_old, trial):
    """Pass 1 on particles a0 ≤ a < a1: H_a = F_a − I, stress and P_a L_a (gather over neighbours).

    st, mt, trial : the fields of a :class:`SolidStencil`, a :class:`SolidMaterial` and a :class:`TrialState`
    (plain tuples); u3 : (N, 3) displacements [m]; eps_p_old : (N, 3, 3) committed plastic strain [-].
    """
    _, vol, nbr_ptr, nbr_idx, gradw, lmat, _ = st
    mode, plane_stress, lam, mu, young, nu, sigma_y = mt
    hgrad, pl, sig, eps_p_new, dep, psi, status = trial
    work = np.empty((5, 3, 3))
    acc = work[3]
    pk = work[4]
    for a in range(a0, a1):
        acc[:, :] = 0.0
        for p in range(nbr_ptr[a], nbr_ptr[a + 1]):
            b = nbr_idx[p]
            vb = vol[b]
            for i in range(3):
                du = vb * (u3[b, i] - u3[a, i])
                for j in range(3):
                    acc[i, j] += du * gradw[p, j]
        la = lmat[a]
        ha = hgrad[a]
        for i in range(3):
            for j in range(3):
                ha[i, j] = acc[i, 0] * la[j, 0] + acc[i, 1] * la[j, 1] + acc[i, 2] * la[j, 2]
        det = (
            (1.0 + ha[0, 0]) * ((1.0 + ha[1, 1]) * (1.0 + ha[2, 2]) - ha[1, 2] * ha[2, 1])
            - ha[0, 1] * (ha[1, 0] * (1.0 + ha[2, 2]) - ha[1, 2] * ha[2, 0])
            + ha[0, 2] * (ha[1, 0] * ha[2, 1] - (1.0 + ha[1, 1]) * ha[2, 0])
        )
        if not np.isfinite(det):
            status[a] = NONFINITE
            continue
        if det <= 0.0:
            status[a] = INVERTED
            continue
        dep[a], psi[a], status[a] = _pk1(
            ha, eps_p_old[a], mode, plane_stress, lam, mu, young, nu, sigma_y, pk, sig[a], eps_p_new[a], work
        )
        _matmul3(pk, la, pl[a])


@njit(cache=True)
def _force_rows(a0, a1, st, u3, hgrad, pl, hg, depth, f_out, e_hg):
    """Pass 2 on particles a0 ≤ a < a1: f_a = depth V_a Σ_b V_b (P_aL_a + P_bL_b) ∇W_ab + hourglass.

    st : the fields of a :class:`SolidStencil`; hgrad, pl : H and P L of pass 1; hg : α_hg E [Pa];
    depth [m] (1 in 3-D); f_out : (N, 3) forces [N] and e_hg : (N,) hourglass energies [J], written.
    """
    x3, vol, nbr_ptr, nbr_idx, gradw, _, whg = st
    for a in range(a0, a1):
        f0 = 0.0
        f1 = 0.0
        f2 = 0.0
        h0 = 0.0
        h1 = 0.0
        h2 = 0.0
        eh = 0.0
        scale = depth * vol[a]
        for p in range(nbr_ptr[a], nbr_ptr[a + 1]):
            b = nbr_idx[p]
            vb = vol[b]
            g0 = gradw[p, 0]
            g1 = gradw[p, 1]
            g2 = gradw[p, 2]
            f0 += vb * ((pl[a, 0, 0] + pl[b, 0, 0]) * g0 + (pl[a, 0, 1] + pl[b, 0, 1]) * g1
                        + (pl[a, 0, 2] + pl[b, 0, 2]) * g2)  # fmt: skip
            f1 += vb * ((pl[a, 1, 0] + pl[b, 1, 0]) * g0 + (pl[a, 1, 1] + pl[b, 1, 1]) * g1
                        + (pl[a, 1, 2] + pl[b, 1, 2]) * g2)  # fmt: skip
            f2 += vb * ((pl[a, 2, 0] + pl[b, 2, 0]) * g0 + (pl[a, 2, 1] + pl[b, 2, 1]) * g1
                        + (pl[a, 2, 2] + pl[b, 2, 2]) * g2)  # fmt: skip
            if hg > 0.0:
                c0, c1, c2, e = hourglass_pair(
                    hgrad, a, b, x3[b, 0] - x3[a, 0], x3[b, 1] - x3[a, 1], x3[b, 2] - x3[a, 2],
                    u3[b, 0] - u3[a, 0], u3[b, 1] - u3[a, 1], u3[b, 2] - u3[a, 2], hg * scale * vb * whg[p],
                )  # fmt: skip
                h0 += c0
                h1 += c1
                h2 += c2
                eh += e
        f_out[a, 0] = f0 * scale + h0
        f_out[a, 1] = f1 * scale + h1
        f_out[a, 2] = f2 * scale + h2
        e_hg[a] = eh


def _stress_pass(nchunk, st, mt, u3, eps_p_old, trial):
    """Pass 1 (:func:`_stress_rows`) over all particles in ``nchunk`` row blocks (each row written by one block)."""
    n = u3.shape[0]
    for c in prange(nchunk):
        _stress_rows(c * n // nchunk, (c + 1) * n // nchunk, st, mt, u3, eps_p_old, trial)


def _force_pass(nchunk, st, u3, hgrad, pl, hg, depth, f_out, e_hg):
    """Pass 2 (:func:`_force_rows`) over all particles in ``nchunk`` row blocks (gather: race-free)."""
    n = u3.shape[0]
    for c in prange(nchunk):
        _force_rows(c * n // nchunk, (c + 1) * n // nchunk, st, u3, hgrad, pl, hg, depth, f_out, e_hg)


# each a (parallel, serial) pair of drivers (:mod:`..core.parallel`); :func:`_run_rows` picks one
_stress_pass = parallel_and_serial(_stress_pass)
_force_pass = parallel_and_serial(_force_pass)

PARALLEL_MIN_PAIRS = 200_000  # below this a parallel launch costs more than it saves (threads wake-up ~0.1–1 ms)


def _run_rows(drivers, n_pairs, *args):
    """Run a row-block kernel: ``drivers`` = (parallel, serial) of :func:`..core.parallel.parallel_and_serial`.

    One block on the serial driver for small problems or one thread, else 4 blocks per thread on the parallel one
    (the same rows in the same order either way: bit-identical).
    """
    parallel, serial = drivers
    threads = numba.get_num_threads()
    if threads == 1 or n_pairs < PARALLEL_MIN_PAIRS:
        serial(1, *args)
    else:
        parallel(4 * threads, *args)


class TangentOperator:
    """Matrix-free consistent tangent J of a :class:`TLSPHSolid` at one state (from ``tangent_operator(q)``).

    ``matvec(v)`` returns J v [N] for flat v (N·dim,) [m]; ``block_diagonal()`` the (N, dim, dim) diagonal
    blocks J_aa [N/m] (for a block-Jacobi preconditioner). The state (u, H, A = ∂P/∂F) is copied at creation,
    so later evaluations of the body do not change the operator. ``shape`` is (N·dim, N·dim).
    """

    def __init__(self, body, ts: tuple, atan, u3, hgrad):
        self._body, self._ts, self._u3, self._hgrad = body, ts, u3, hgrad
        self._atan = atan.copy()
        self.shape = (body.n_dof, body.n_dof)
        self._v3 = np.zeros((body.n, 3))
        self._dh = np.zeros((body.n, 3, 3))
        self._dp = np.zeros((body.n, 3, 3))
        self._out = np.zeros((body.n, 3))

    def _args(self):
        return self._ts, self._u3, self._atan, self._hgrad

    def matvec(self, v) -> np.ndarray:
        """J v (N·dim,) [N] for v (N·dim,) [m]."""
        b = self._body
        self._v3[:, : b.dim] = np.asarray(v, dtype=float).reshape(b.n, b.dim)
        args = self._args() + (self._v3, self._dh, self._dp, self._out)
        for stage in (0, 1):
            _run_rows(_jv_pass, b.nbrs.n_pairs, *args, stage)
        return self._out[:, : b.dim].reshape(-1).copy()

    def __matmul__(self, v):
        return self.matvec(v)

    def block_diagonal(self) -> np.ndarray:
        """(N, dim, dim) diagonal blocks J_aa [N/m]."""
        b = self._body
        out = np.zeros((b.n, 3, 3))
        _run_rows(_diag_block_pass, b.nbrs.n_pairs, *self._args(), out)
        return out[:, : b.dim, : b.dim].copy()


class TLSPHSolid:
    """TLSPH continuum body (module docstring).

    Parameters
    ----------
    x_ref : (N, dim) float — reference particle positions [m], dim = 1, 2 or 3
    spacing : float — particle spacing dx [m]; volumes V = dx^dim unless ``volume`` is given
    material : TapeMaterial — density [kg/m³], E [Pa], G [Pa], σ_y [Pa] (``inf`` for elastic)
    h : float — smoothing length [m] (default 1.3 dx, docs/theory/sph.md §1.1)
    kernel : "wendland_c2" (default) or "quintic"
    stress : "linear" (small strain) or "svk" (St-Venant–Kirchhoff, rotation-invariant)
    plane : "strain" or "stress" — the 2-D assumption (ignored in 3-D)
    hourglass : float — α_hg [-] (0.1 default; 0 disables)
    depth : float — out-of-plane thickness in 2-D [m] (cross-section area in 1-D [m²]); 1 in 3-D
    volume : (N,) float, optional — particle volumes [m^dim]
    """

    def __init__(
        self,
        x_ref,
        spacing: float,
        material: TapeMaterial,
        *,
        h: float | None = None,
        kernel="wendland_c2",
        stress: str = "linear",
        plane: str = "strain",
        hourglass: float = 0.1,
        depth: float = 1.0,
        volume=None,
    ):
        x_ref = np.ascontiguousarray(np.asarray(x_ref, dtype=float))
        if x_ref.ndim != 2 or x_ref.shape[1] not in (1, 2, 3):
            raise ModelInputError(f"x_ref must have shape (N, dim), dim in 1..3, got {x_ref.shape}")
        if not (spacing > 0 and np.isfinite(spacing)):
            raise ModelInputError(f"spacing must be a positive length in metres, got {spacing!r}")
        if stress not in _STRESS:
            raise ModelInputError(f"stress = {stress!r}: expected one of {sorted(_STRESS)}")
        if plane not in ("strain", "stress"):
            raise ModelInputError(f"plane = {plane!r}: expected 'strain' or 'stress'")
        if not (hourglass >= 0 and np.isfinite(hourglass)):
            raise ModelInputError(f"hourglass must be a non-negative number, got {hourglass!r}")
        if not (depth > 0 and np.isfinite(depth)):
            raise ModelInputError(f"depth must be positive [m], got {depth!r}")
        self.dim = x_ref.shape[1]
        self.n = x_ref.shape[0]
        self.x_ref = x_ref
        self.spacing = float(spacing)
        self.h = 1.3 * spacing if h is None else float(h)
        if not (self.h > 0 and np.isfinite(self.h)):
            raise ModelInputError(f"h must be a positive length in metres, got {h!r}")
        self.kernel = get_kernel(kernel)
        self.material = material
        self.stress_model = stress
        self.plane = plane if self.dim == 2 else ("stress" if self.dim == 1 else "strain")
        self.alpha_hg = float(hourglass)
        self.depth = float(depth) if self.dim < 3 else 1.0
        vol = np.full(self.n, spacing**self.dim) if volume is None else np.asarray(volume, dtype=float)
        if vol.shape != (self.n,) or np.any(~(vol > 0)):
            raise ModelInputError(f"volume must be {self.n} positive values [m^{self.dim}]")
        self.vol = np.ascontiguousarray(vol)
        self.mass = material.density * self.vol * self.depth
        young, nu = material.youngs_modulus, material.poisson_ratio
        self._lam = young * nu / ((1 + nu) * (1 - 2 * nu))
        self._mu = material.shear_modulus
        self.nbrs: Neighbours = find_neighbours(x_ref, self.kernel.support(self.h))
        self.w, self.gradw = pair_kernel(x_ref, self.nbrs, self.h, self.kernel, self.dim)
        self.lmat = correction_matrices(x_ref, self.vol, self.nbrs, self.gradw, self.dim)
        self._x3 = as3(x_ref)
        sep2 = np.sum((self._x3[self.nbrs.owners()] - self._x3[self.nbrs.nbr_idx]) ** 2, axis=1)
        self._w_hg = self.w / sep2  # W_ab/|X_ab|² for the hourglass penalty (pairs never coincide: r > 0)
        self.u = np.zeros((self.n, self.dim))
        self.v = np.zeros((self.n, self.dim))
        self.t = 0.0
        self.eps_p = np.zeros((self.n, 3, 3))
        self.eps_bar = np.zeros(self.n)
        self.dissipation = 0.0
        self._u3 = np.zeros((self.n, 3))
        self._f3 = np.zeros((self.n, 3))
        self.grad_u = np.zeros((self.n, 3, 3))  # H = F − I of the last evaluation
        self._pl = np.zeros((self.n, 3, 3))
        self.cauchy = np.zeros((self.n, 3, 3))
        self._eps_p_trial = np.zeros((self.n, 3, 3))
        self._dep_trial = np.zeros(self.n)
        self._psi = np.zeros(self.n)
        self._e_hg = np.zeros(self.n)
        self._status = np.zeros(self.n, dtype=np.int64)
        self.stencil = SolidStencil(self._x3, self.vol, self.nbrs.nbr_ptr, self.nbrs.nbr_idx, self.gradw, self.lmat,
                                    self._w_hg)  # fmt: skip
        self.kernel_stencil = tuple(self.stencil)  # as the kernels take it (docs/contributing.md §3)
        self.constitutive = SolidMaterial(
            _STRESS[self.stress_model], self.plane == "stress", self._lam, self._mu, material.youngs_modulus,
            material.poisson_ratio, material.yield_stress,
        )  # fmt: skip
        self._kernel_constitutive = tuple(self.constitutive)
        self._trial = tuple(TrialState(self.grad_u, self._pl, self.cauchy, self._eps_p_trial, self._dep_trial,
                                       self._psi, self._status))  # fmt: skip
        self.evaluate(self.u)

    # --- solver interface -------------------------------------------------------------------------------
    @property
    def n_dof(self) -> int:
        """Number of displacement DOFs, N·dim."""
        return self.n * self.dim

    @property
    def dofs_per_node(self) -> int:
        return self.dim

    @property
    def q(self) -> np.ndarray:
        """Flat view of the displacement u (N·dim,) [m]."""
        return self.u.reshape(-1)

    @q.setter
    def q(self, value):
        self.u[...] = np.asarray(value, dtype=float).reshape(self.n, self.dim)

    @property
    def qdot(self) -> np.ndarray:
        """Flat view of the velocity (N·dim,) [m/s]."""
        return self.v.reshape(-1)

    @qdot.setter
    def qdot(self, value):
        self.v[...] = np.asarray(value, dtype=float).reshape(self.n, self.dim)

    def dof_scale(self) -> np.ndarray:
        """(dim,) length scale of each DOF component [m] (h): finite-difference steps are a fraction of it."""
        return np.full(self.dim, self.h)

    def dof_mass(self) -> np.ndarray:
        """(N·dim,) lumped mass of each DOF [kg]."""
        return np.repeat(self.mass, self.dim)

    def wave_speed(self) -> float:
        """P-wave speed c_P = √((λ + 2G)/ρ) [m/s] (plane stress: √(E/(ρ(1−ν²)))) (docs/theory/sph.md §2.6)."""
        m = self.material
        if self.plane == "stress":
            return math.sqrt(m.youngs_modulus / (m.density * (1 - m.poisson_ratio**2)))
        return math.sqrt((self._lam + 2 * self._mu) / m.density)

    def critical_dt(self, cfl: float = 0.3) -> float:
        """Explicit time step cfl·h/c_P [s] (docs/theory/sph.md §2.6: 0.3–0.6)."""
        return cfl * self.h / self.wave_speed()

    def evaluate(self, u) -> np.ndarray:
        """Internal forces (N, dim) [N] at displacement u (N, dim) [m] from the committed plastic state.

        The trial plastic state, stress and energies are kept until the next call; :meth:`commit` accepts them.
        Raises ``ModelInputError`` if a particle's deformation gradient is inverted or not finite.
        """
        u = np.asarray(u, dtype=float).reshape(self.n, self.dim)
        self._u3[:, : self.dim] = u
        self._status[:] = OK
        n_pairs, st = self.nbrs.n_pairs, self.kernel_stencil
        _run_rows(_stress_pass, n_pairs, st, self._kernel_constitutive, self._u3, self.eps_p, self._trial)
        if np.any(self._status != OK):
            bad = int(np.flatnonzero(self._status != OK)[0])
            what = {INVERTED: "inverted (det F ≤ 0)", NONFINITE: "not finite", RETURN_FAILED: "not returnable"}
            raise ModelInputError(
                f"deformation at particle {bad} (X = {self.x_ref[bad].tolist()} m) is "
                f"{what.get(int(self._status[bad]), 'invalid')}; the load or time step is too large"
            )
        _run_rows(
            _force_pass, n_pairs, st, self._u3, self.grad_u, self._pl, self.alpha_hg * self.material.youngs_modulus,
            self.depth, self._f3, self._e_hg,
        )  # fmt: skip
        return self._f3[:, : self.dim].copy()

    def internal_forces(self, q) -> np.ndarray:
        """Flat internal forces (N·dim,) [N] at flat displacements q [m] (see :meth:`evaluate`)."""
        return self.evaluate(q).reshape(-1)

    def _tangent_setup(self) -> tuple:
        """The fields of the :class:`.tangent.TangentStencil` (a plain tuple; built once, with A = ∂P/∂F's array)."""
        if getattr(self, "_tan", None) is None:
            nb = self.nbrs
            wpair = np.empty((nb.n_pairs, 3))
            wself = np.empty((self.n, 3))
            stencil_weights(nb.nbr_ptr, nb.nbr_idx, self.vol, self.gradw, self.lmat, wpair, wself)
            pat = sp.csr_matrix(self.block_pattern())
            pat.sort_indices()
            owners = nb.owners()
            khg = (self.alpha_hg * self.material.youngs_modulus * self.depth) * self.vol[owners] * self.vol[
                nb.nbr_idx] * self._w_hg  # fmt: skip
            self.tangent_stencil = TangentStencil(
                self._x3, nb.nbr_ptr, nb.nbr_idx, nb.reverse(), wpair, wself, self.depth * self.vol,
                self.alpha_hg > 0, khg, pat.indptr.astype(np.int64), pat.indices.astype(np.int64),
            )  # fmt: skip
            self._tan = tuple(self.tangent_stencil)
            self._atan = np.zeros((self.n, 3, 3, 3, 3))  # A = ∂P/∂F per particle [Pa], filled per evaluation
        return self._tan

    def tangent(self, q) -> sp.bsr_matrix:
        """Consistent tangent J = ∂f_int/∂q (n_dof × n_dof, BSR of dim×dim blocks) [N/m] at flat q [m].

        Exact derivative of :meth:`internal_forces` (trial plastic state from the committed one, consistent
        return-map tangent; :mod:`.tangent`), on the 2-ring pattern of :meth:`block_pattern`. Leaves the
        model's trial state at q. Raises ``ModelInputError`` as :meth:`evaluate` does.
        """
        ts = self._material_tangent(q)
        kptr, kidx = self.tangent_stencil.kptr, self.tangent_stencil.kidx
        kdata = np.zeros((kidx.shape[0], 3, 3))
        _run_rows(_assemble_pass, self.nbrs.n_pairs * 10, ts, self._u3, self._atan, self.grad_u, kdata)
        d = self.dim
        return sp.bsr_matrix((np.ascontiguousarray(kdata[:, :d, :d]), kidx, kptr), shape=(self.n_dof,) * 2)

    def tangent_operator(self, q) -> TangentOperator:
        """Matrix-free J = ∂f_int/∂q at flat q [m]: the same operator as :meth:`tangent`, never assembled.

        A product costs two passes over the pairs (about one residual evaluation) instead of the ~500 3×3
        blocks per row of the assembled 3-D tangent. Leaves the model's trial state at q.
        """
        ts = self._material_tangent(q)
        return TangentOperator(self, ts, self._atan, self._u3.copy(), self.grad_u.copy())

    def _material_tangent(self, q) -> tuple:
        """Evaluate at q and fill the per-particle A = ∂P/∂F; returns the tangent stencil (:meth:`_tangent_setup`)."""
        self.internal_forces(q)
        ts = self._tangent_setup()
        v3, v2 = material_voigt_maps()
        status = np.zeros(self.n, dtype=np.int64)
        _run_rows(
            _material_tangent_pass, self.nbrs.n_pairs, self._kernel_constitutive, self.grad_u, self.eps_p, v3, v2,
            self._atan, status,
        )  # fmt: skip
        if np.any(status != OK):
            bad = int(np.flatnonzero(status != OK)[0])
            raise ModelInputError(f"tangent: the return mapping failed at particle {bad} (X = {self.x_ref[bad]} m)")
        return ts

    def commit(self):
        """Accept the trial plastic state of the last evaluation (an accepted step)."""
        if not np.isfinite(self.material.yield_stress):
            return  # elastic material: no plastic state to commit
        self.eps_p[...] = self._eps_p_trial
        self.eps_bar += self._dep_trial
        self.dissipation += float(np.sum(self.depth * self.vol * self._dep_trial)) * self.material.yield_stress

    def energy(self) -> dict:
        """Energies of the last evaluation [J]: elastic, hourglass, kinetic, plastic dissipation (committed)."""
        return {
            "elastic": float(np.sum(self.depth * self.vol * self._psi)),
            "hourglass": float(np.sum(self._e_hg)),
            "kinetic": float(0.5 * np.sum(self.mass[:, None] * self.v**2)),
            "dissipation": self.dissipation,
        }

    def strain_energy(self) -> float:
        """Elastic + hourglass energy of the last evaluation [J]."""
        e = self.energy()
        return e["elastic"] + e["hourglass"]

    def block_pattern(self) -> sp.csr_matrix:
        """(N, N) sparsity of ∂f_a/∂u_b between particles: the 2-ring of the neighbour graph (with self)."""
        nb = self.nbrs
        a = sp.csr_matrix((np.ones(nb.n_pairs), nb.nbr_idx, nb.nbr_ptr), shape=(self.n, self.n)) + sp.eye(self.n)
        a2 = (a @ a).tocsr()
        a2.data[:] = 1.0
        return a2

    # --- state and output ---------------------------------------------------------------------------------
    def get_state(self) -> dict:
        """Copies of everything that defines the future (u, v, t, plastic state, dissipation), for rollback."""
        return {
            "u": self.u.copy(),
            "v": self.v.copy(),
            "t": self.t,
            "eps_p": self.eps_p.copy(),
            "eps_bar": self.eps_bar.copy(),
            "dissipation": self.dissipation,
        }

    def set_state(self, state: dict):
        """Restore a state from :meth:`get_state` (bit-identical)."""
        self.u[...] = state["u"]
        self.v[...] = state["v"]
        self.t = float(state["t"])
        self.eps_p[...] = state["eps_p"]
        self.eps_bar[...] = state["eps_bar"]
        self.dissipation = float(state["dissipation"])
        self.evaluate(self.u)

    @property
    def deformation_gradient(self) -> np.ndarray:
        """(N, 3, 3) F = I + H of the last evaluation [-]."""
        return self.grad_u + np.eye(3)

    def positions(self) -> np.ndarray:
        """(N, dim) current positions X + u [m]."""
        return self.x_ref + self.u

    def von_mises(self) -> np.ndarray:
        """(N,) von Mises stress of the last evaluation [Pa]."""
        from ..core.plasticity import von_mises

        return von_mises(self.cauchy)
