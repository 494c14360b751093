"""Consistent (analytic) tangent J = ∂f/∂u of the TLSPH solid's internal forces, assembled in numba.

The deformation gradient of particle a is linear in the displacements of its stencil S(a) = {a} ∪ N(a):

    H_a = F_a − I = Σ_{c ∈ S(a)} u_c ⊗ w_ac,   w_ab = V_b L_a ∇W_ab (b ∈ N(a)),   w_aa = −Σ_b w_ab,

and the stress part of the force is f_c = −∂Π/∂u_c with Π = Σ_a V_a ψ(F_a) (:mod:`.tlsph`), so

    J_cd,ik = −Σ_a V_a Σ_jl A_a,ijkl w_ac,j w_ad,l,    A = ∂P/∂F,                                   (1)

a sum over the particles a whose stencil holds both c and d: J couples the 2-ring of the neighbour graph.
With C the consistent (algorithmic) tangent of the return map [SimoHughes1998 box 3.2 with H = 0; plane
stress: SimoTaylor1986] (elastic C: isotropic Hooke with 2G):

- small strain, P = σ(sym H): A_ijkl = C_ijkl;
- St-Venant–Kirchhoff, P = F S(E): A_ijkl = δ_ik S_lj + Σ_mq F_im C_mjlq F_kq (material + geometric
  stiffness) [BonetWood2008 §5.4].

The Ganzenmüller hourglass force on a from b, f = −k g x/r² with x = X_ba + u_b − u_a, r² = x·x,
γ = ½(H_a + H_b) X_ba − (u_b − u_a) and g = γ·x (:mod:`.hourglass`), has the exact derivative

    δf = −(k/r²) [ x xᵀ (½(δH_a + δH_b) X_ba) + (−x xᵀ + x γᵀ + g I − 2 g x xᵀ/r²) δ(u_b − u_a) ],   (2)

where δH_a X_ba = Σ_{c ∈ S(a)} δu_c (w_ac · X_ba). The hourglass force is not the gradient of an energy
(F is held fixed in its potential), so J is not exactly symmetric; the stress part (1) is.

J is assembled row by row (a particle's 3×3 block row is written by one loop iteration only, so the
threaded version is race-free and its result does not depend on the number of threads) into the CSR block
pattern of :meth:`.tlsph.TLSPHSolid.block_pattern`, and returned as a scipy BSR matrix of dim×dim blocks. Each
row-block kernel's parallel and serial driver are compiled from one body (:mod:`..core.parallel`); the kernels take
the arrays fixed for a body as one :class:`TangentStencil`, passed as the plain tuple of its fields.

References
----------
[SimoHughes1998] J. C. Simo, T. J. R. Hughes, *Computational Inelasticity*, Springer (1998) §3.3.
[SimoTaylor1986] J. C. Simo, R. L. Taylor, IJNME 22 (1986) 649–670.
[BonetWood2008] J. Bonet, R. D. Wood, *Nonlinear Continuum Mechanics for Finite Element Analysis*, 2nd ed.,
Cambridge (2008).
[Ganzenmueller2015] G. C. Ganzenmüller, CMAME 286 (2015) 87–106.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit, prange

from ..core.parallel import parallel_and_serial
from ..core.plasticity import return_map_3d, return_map_plane_stress, tangent_3d, tangent_plane_stress

LINEAR = 0  # the stress modes of .solid (kept equal)
SVK = 1

OK = 0
RETURN_FAILED = 3  # plane-stress return mapping did not converge (same code as .solid)

# Voigt index of the tensor pair (i, j): (11, 22, 33, 23, 13, 12), engineering shear (tangent_3d's order)
_V3 = np.array([[0, 5, 4], [5, 1, 3], [4, 3, 2]], dtype=np.int64)
# plane-stress Voigt (11, 22, 12); −1 for out-of-plane pairs (σ_i3 = 0)
_V2 = np.array([[0, 2, -1], [2, 1, -1], [-1, -1, -1]], dtype=np.int64)


class TangentStencil(NamedTuple):
    """What the tangent kernels read of a TLSPH discretisation: fixed once it is built (N particles, nnz pairs).

    x3 : (N, 3) reference positions X [m]; nbr_ptr, nbr_idx : CSR neighbour lists; rev : (nnz,) the reverse pair
    (b, a) of each pair (a, b); wpair : (nnz, 3) w_ab [1/m]; wself : (N, 3) w_aa [1/m] (:func:`stencil_weights`)
    svol : (N,) depth·V_a [m³]; with_hg : whether the hourglass term (2) is on; khg : (nnz,) its pair stiffness
    k [N/m]; kptr, kidx : the CSR block pattern of J (:meth:`.tlsph.TLSPHSolid.block_pattern`)
    """

    x3: np.ndarray
    nbr_ptr: np.ndarray
    nbr_idx: np.ndarray
    rev: np.ndarray
    wpair: np.ndarray
    wself: np.ndarray
    svol: np.ndarray
    with_hg: bool
    khg: np.ndarray
    kptr: np.ndarray
    kidx: np.ndarray


@njit(cache=True)
def stencil_weights(nbr_ptr, nbr_idx, vol, gradw, lmat, wpair, wself):
    """w_ab = V_b L_a ∇W_ab into ``wpair`` (nnz, 3) [1/m] and w_aa = −Σ_b w_ab into ``wself`` (N, 3) [1/m]."""
    n = nbr_ptr.shape[0] - 1
    for a in range(n):
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        la = lmat[a]
        for p in range(nbr_ptr[a], nbr_ptr[a + 1]):
            vb = vol[nbr_idx[p]]
            for i in range(3):
                wpair[p, i] = vb * (la[i, 0] * gradw[p, 0] + la[i, 1] * gradw[p, 1] + la[i, 2] * gradw[p, 2])
            s0 += wpair[p, 0]
            s1 += wpair[p, 1]
            s2 += wpair[p, 2]
        wself[a, 0] = -s0
        wself[a, 1] = -s1
        wself[a, 2] = -s2


@njit(cache=True)
def _constitutive_tangent(e, eps_p_old, plane_stress, lam, mu, young, nu, sigma_y, v3, v2, s_out, c_out):
    """Stress S (or σ) [Pa] and consistent tangent C_ijkl = ∂S_ij/∂E_kl [Pa] (3, 3, 3, 3) at strain ``e``.

    Returns a status (OK, or RETURN_FAILED from the plane-stress return).
    """
    c_out[:, :, :, :] = 0.0
    s_out[:, :] = 0.0
    if not plane_stress:
        scratch = np.empty((3, 3))
        return_map_3d(e, eps_p_old, lam, mu, sigma_y, s_out, scratch)
        cv = np.empty((6, 6))
        tangent_3d(e, eps_p_old, lam, mu, sigma_y, cv)
        for i in range(3):
            for j in range(3):
                for k in range(3):
                    for m in range(3):
                        c_out[i, j, k, m] = cv[v3[i, j], v3[k, m]]
        return OK
    ev = np.array([e[0, 0], e[1, 1], 2.0 * e[0, 1]])
    pv = np.array([eps_p_old[0, 0], eps_p_old[1, 1], 2.0 * eps_p_old[0, 1]])
    sv = np.empty(3)
    pn = np.empty(3)
    _dep, dgam, st = return_map_plane_stress(ev, pv, young, nu, sigma_y, sv, pn)
    cv = np.empty((3, 3))
    tangent_plane_stress(sv, dgam, young, nu, cv)
    s_out[0, 0] = sv[0]
    s_out[1, 1] = sv[1]
    s_out[0, 1] = sv[2]
    s_out[1, 0] = sv[2]
    for i in range(2):
        for j in range(2):
            for k in range(2):
                for m in range(2):
                    c_out[i, j, k, m] = cv[v2[i, j], v2[k, m]]
    return OK if st == 0 else RETURN_FAILED


@njit(cache=True)
def _material_tangent_rows(a0, a1, mt, hgrad, eps_p_old, v3, v2, a_out, status):
    """A_a = ∂P/∂F (3, 3, 3, 3) [Pa] at particles a0 ≤ a < a1 from H = F − I and the committed ε_p.

    mt : the fields of a :class:`.tlsph.SolidMaterial` (a plain tuple); v3, v2 : :func:`material_voigt_maps`.
    """
    mode, plane_stress, lam, mu, young, nu, sigma_y = mt
    e = np.empty((3, 3))
    s = np.empty((3, 3))
    c = np.empty((3, 3, 3, 3))
    for a in range(a0, a1):
        h = hgrad[a]
        for i in range(3):
            for j in range(3):
                e[i, j] = 0.5 * (h[i, j] + h[j, i])
                if mode == SVK:
                    e[i, j] += 0.5 * (h[0, i] * h[0, j] + h[1, i] * h[1, j] + h[2, i] * h[2, j])
        status[a] = _constitutive_tangent(e, eps_p_old[a], plane_stress, lam, mu, young, nu, sigma_y, v3, v2, s, c)
        aa = a_out[a]
        if mode == LINEAR:
            aa[:, :, :, :] = c
            continue
        for i in range(3):
            for j in range(3):
                for k in range(3):
                    for m in range(3):
                        acc = s[m, j] if i == k else 0.0
                        for p in range(3):
                            fip = h[i, p] + (1.0 if i == p else 0.0)
                            for q in range(3):
                                acc += fip * c[p, j, m, q] * (h[k, q] + (1.0 if k == q else 0.0))
                        aa[i, j, k, m] = acc


@njit(cache=True, inline="always")
def _add_block(kdata, e, q, scale, w):
    """kdata[e][i, k] += scale Σ_l q[i, k, l] w_l."""
    for i in range(3):
        for k in range(3):
            kdata[e, i, k] += scale * (q[i, k, 0] * w[0] + q[i, k, 1] * w[1] + q[i, k, 2] * w[2])


@njit(cache=True)
def _stress_tangent_rows(c0, c1, ts, atan, kdata, pos):
    """Equation (1) for the block rows c0 ≤ c < c1 (``pos`` (N,) int64 scratch, all −1 on entry and exit)."""
    _, nbr_ptr, nbr_idx, rev, wpair, wself, svol, _, _, kptr, kidx = ts
    q = np.empty((3, 3, 3))
    for c in range(c0, c1):
        for e in range(kptr[c], kptr[c + 1]):
            pos[kidx[e]] = e
        for m in range(-1, nbr_ptr[c + 1] - nbr_ptr[c]):
            if m < 0:
                a = c
                wac = wself[c]
            else:
                p = nbr_ptr[c] + m
                a = nbr_idx[p]
                wac = wpair[rev[p]]
            aa = atan[a]
            for i in range(3):
                for k in range(3):
                    for ll in range(3):
                        q[i, k, ll] = aa[i, 0, k, ll] * wac[0] + aa[i, 1, k, ll] * wac[1] + aa[i, 2, k, ll] * wac[2]
            s = -svol[a]
            _add_block(kdata, pos[a], q, s, wself[a])
            for p2 in range(nbr_ptr[a], nbr_ptr[a + 1]):
                _add_block(kdata, pos[nbr_idx[p2]], q, s, wpair[p2])
        for e in range(kptr[c], kptr[c + 1]):
            pos[kidx[e]] = -1


@njit(cache=True, inline="always")
def _add_rank1(kdata, e, coef, x):
    """kdata[e] += coef x xᵀ."""
    for i in range(3):
        for k in range(3):
            kdata[e, i, k] += coef * x[i] * x[k]


@njit(cache=True)
def _hourglass_tangent_rows(a0, a1, ts, u3, hgrad, kdata, pos):
    """Equation (2) for the block rows a0 ≤ a < a1 (``pos`` as in :func:`_stress_tangent_rows`)."""
    x3, nbr_ptr, nbr_idx, _, wpair, wself, _, _, khg, kptr, kidx = ts
    xr = np.empty(3)
    xc = np.empty(3)
    gam = np.empty(3)
    for a in range(a0, a1):
        for e in range(kptr[a], kptr[a + 1]):
            pos[kidx[e]] = e
        for p in range(nbr_ptr[a], nbr_ptr[a + 1]):
            b = nbr_idx[p]
            for i in range(3):
                xr[i] = x3[b, i] - x3[a, i]
                du = u3[b, i] - u3[a, i]
                xc[i] = xr[i] + du
                gam[i] = -du
            for i in range(3):
                for j in range(3):
                    gam[i] += 0.5 * (hgrad[a, i, j] + hgrad[b, i, j]) * xr[j]
            r2 = xc[0] * xc[0] + xc[1] * xc[1] + xc[2] * xc[2]
            if r2 == 0.0:
                continue
            k = khg[p]
            g = gam[0] * xc[0] + gam[1] * xc[1] + gam[2] * xc[2]
            eab = pos[b]
            eaa = pos[a]
            for i in range(3):
                for j in range(3):
                    md = -(k / r2) * (-xc[i] * xc[j] + xc[i] * gam[j] - 2.0 * g * xc[i] * xc[j] / r2)
                    if i == j:
                        md -= (k / r2) * g
                    kdata[eab, i, j] += md
                    kdata[eaa, i, j] -= md
            coef = -0.5 * k / r2
            for sb in range(2):  # the δH_a X (stencil of a) and δH_b X (stencil of b) terms
                o = a if sb == 0 else b
                w = wself[o]
                _add_rank1(kdata, pos[o], coef * (w[0] * xr[0] + w[1] * xr[1] + w[2] * xr[2]), xc)
                for p2 in range(nbr_ptr[o], nbr_ptr[o + 1]):
                    w = wpair[p2]
                    _add_rank1(kdata, pos[nbr_idx[p2]], coef * (w[0] * xr[0] + w[1] * xr[1] + w[2] * xr[2]), xc)
        for e in range(kptr[a], kptr[a + 1]):
            pos[kidx[e]] = -1


def _material_tangent_pass(nchunk, mt, hgrad, eps_p_old, v3, v2, a_out, status):
    """:func:`_material_tangent_rows` over all particles in ``nchunk`` row blocks."""
    n = hgrad.shape[0]
    for c in prange(nchunk):
        _material_tangent_rows(c * n // nchunk, (c + 1) * n // nchunk, mt, hgrad, eps_p_old, v3, v2, a_out, status)


@njit(cache=True)
def _assemble_rows(r0, r1, ts, u3, atan, hgrad, kdata):
    """Equations (1) and (2) (the latter if ``with_hg``) on the block rows r0 ≤ c < r1.

    ts : the fields of a :class:`TangentStencil` (a plain tuple); u3 : (N, 3) displacements [m]; atan : (N, 3, 3,
    3, 3) A = ∂P/∂F [Pa]; hgrad : (N, 3, 3) H [-]; kdata : (nblocks, 3, 3) the blocks of J [N/m], added to.
    """
    with_hg, kptr = ts[7], ts[9]
    pos = np.full(kptr.shape[0] - 1, -1, dtype=np.int64)
    _stress_tangent_rows(r0, r1, ts, atan, kdata, pos)
    if with_hg:
        _hourglass_tangent_rows(r0, r1, ts, u3, hgrad, kdata, pos)


def _assemble_pass(nchunk, ts, u3, atan, hgrad, kdata):
    """:func:`_assemble_rows` over all block rows in ``nchunk`` row blocks (one scratch map each)."""
    n = ts[9].shape[0] - 1
    for c in prange(nchunk):
        _assemble_rows(c * n // nchunk, (c + 1) * n // nchunk, ts, u3, atan, hgrad, kdata)


# each a (parallel, serial) pair of drivers (:mod:`..core.parallel`); :func:`.tlsph._run_rows` picks one
_material_tangent_pass = parallel_and_serial(_material_tangent_pass)
_assemble_pass = parallel_and_serial(_assemble_pass)


def material_voigt_maps():
    """The (3, 3) Voigt index maps (3-D, plane stress) the tangent kernels take."""
    return _V3, _V2


# --- matrix-free products and diagonal blocks ------------------------------------------------------------------
@njit(cache=True)
def _jv_stress_rows(a0, a1, ts, atan, v3, dh, dp):
    """δH_a = Σ_c v_c ⊗ w_ac and dp_a = −V_a A_a:δH_a [N/m²·m³] on the particles a0 ≤ a < a1."""
    _, nbr_ptr, nbr_idx, _, wpair, wself, svol, _, _, _, _ = ts
    for a in range(a0, a1):
        h = dh[a]
        for i in range(3):
            for j in range(3):
                h[i, j] = v3[a, i] * wself[a, j]
        for p in range(nbr_ptr[a], nbr_ptr[a + 1]):
            b = nbr_idx[p]
            for i in range(3):
                for j in range(3):
                    h[i, j] += v3[b, i] * wpair[p, j]
        aa = atan[a]
        for i in range(3):
            for j in range(3):
                acc = 0.0
                for k in range(3):
                    for m in range(3):
                        acc += aa[i, j, k, m] * h[k, m]
                dp[a, i, j] = -svol[a] * acc


@njit(cache=True)
def _jv_force_rows(c0, c1, ts, u3, hgrad, v3, dh, dp, out):
    """(J v)_c = Σ_{a ∈ S(c)} dp_a w_ac (equation (1)) + the hourglass product (equation (2)), rows c0..c1."""
    x3, nbr_ptr, nbr_idx, rev, wpair, wself, _, with_hg, khg, _, _ = ts
    for c in range(c0, c1):
        o0 = 0.0
        o1 = 0.0
        o2 = 0.0
        w = wself[c]
        o0 += dp[c, 0, 0] * w[0] + dp[c, 0, 1] * w[1] + dp[c, 0, 2] * w[2]
        o1 += dp[c, 1, 0] * w[0] + dp[c, 1, 1] * w[1] + dp[c, 1, 2] * w[2]
        o2 += dp[c, 2, 0] * w[0] + dp[c, 2, 1] * w[1] + dp[c, 2, 2] * w[2]
        for p in range(nbr_ptr[c], nbr_ptr[c + 1]):
            a = nbr_idx[p]
            w = wpair[rev[p]]
            o0 += dp[a, 0, 0] * w[0] + dp[a, 0, 1] * w[1] + dp[a, 0, 2] * w[2]
            o1 += dp[a, 1, 0] * w[0] + dp[a, 1, 1] * w[1] + dp[a, 1, 2] * w[2]
            o2 += dp[a, 2, 0] * w[0] + dp[a, 2, 1] * w[1] + dp[a, 2, 2] * w[2]
            if with_hg:
                h0, h1, h2 = _hourglass_jv_pair(x3, u3, hgrad, dh, v3, c, a, khg[p])
                o0 += h0
                o1 += h1
                o2 += h2
        out[c, 0] = o0
        out[c, 1] = o1
        out[c, 2] = o2


@njit(cache=True, inline="always")
def _hourglass_jv_pair(x3, u3, hgrad, dh, v3, a, b, k):
    """Equation (2) applied to v for the pair (a, b): returns the three components of δf_a [N]."""
    xr0 = x3[b, 0] - x3[a, 0]
    xr1 = x3[b, 1] - x3[a, 1]
    xr2 = x3[b, 2] - x3[a, 2]
    d0 = u3[b, 0] - u3[a, 0]
    d1 = u3[b, 1] - u3[a, 1]
    d2 = u3[b, 2] - u3[a, 2]
    x0 = xr0 + d0
    x1 = xr1 + d1
    x2 = xr2 + d2
    r2 = x0 * x0 + x1 * x1 + x2 * x2
    if r2 == 0.0:
        return 0.0, 0.0, 0.0
    g0 = 0.5 * ((hgrad[a, 0, 0] + hgrad[b, 0, 0]) * xr0 + (hgrad[a, 0, 1] + hgrad[b, 0, 1]) * xr1
                + (hgrad[a, 0, 2] + hgrad[b, 0, 2]) * xr2) - d0  # fmt: skip
    g1 = 0.5 * ((hgrad[a, 1, 0] + hgrad[b, 1, 0]) * xr0 + (hgrad[a, 1, 1] + hgrad[b, 1, 1]) * xr1
                + (hgrad[a, 1, 2] + hgrad[b, 1, 2]) * xr2) - d1  # fmt: skip
    g2 = 0.5 * ((hgrad[a, 2, 0] + hgrad[b, 2, 0]) * xr0 + (hgrad[a, 2, 1] + hgrad[b, 2, 1]) * xr1
                + (hgrad[a, 2, 2] + hgrad[b, 2, 2]) * xr2) - d2  # fmt: skip
    e0 = 0.5 * ((dh[a, 0, 0] + dh[b, 0, 0]) * xr0 + (dh[a, 0, 1] + dh[b, 0, 1]) * xr1
                + (dh[a, 0, 2] + dh[b, 0, 2]) * xr2)  # fmt: skip
    e1 = 0.5 * ((dh[a, 1, 0] + dh[b, 1, 0]) * xr0 + (dh[a, 1, 1] + dh[b, 1, 1]) * xr1
                + (dh[a, 1, 2] + dh[b, 1, 2]) * xr2)  # fmt: skip
    e2 = 0.5 * ((dh[a, 2, 0] + dh[b, 2, 0]) * xr0 + (dh[a, 2, 1] + dh[b, 2, 1]) * xr1
                + (dh[a, 2, 2] + dh[b, 2, 2]) * xr2)  # fmt: skip
    v0 = v3[b, 0] - v3[a, 0]
    v1 = v3[b, 1] - v3[a, 1]
    v2 = v3[b, 2] - v3[a, 2]
    g = g0 * x0 + g1 * x1 + g2 * x2
    s1 = e0 * x0 + e1 * x1 + e2 * x2
    s2 = x0 * v0 + x1 * v1 + x2 * v2
    s3 = g0 * v0 + g1 * v1 + g2 * v2
    kr = -k / r2
    sx = kr * (s1 - s2 + s3 - 2.0 * g * s2 / r2)
    return sx * x0 + kr * g * v0, sx * x1 + kr * g * v1, sx * x2 + kr * g * v2


@njit(cache=True)
def _diag_block_rows(c0, c1, ts, u3, atan, hgrad, out):
    """The 3×3 diagonal blocks J_cc of equations (1) and (2) on the rows c0 ≤ c < c1 (into ``out`` (N, 3, 3))."""
    x3, nbr_ptr, nbr_idx, rev, wpair, wself, svol, with_hg, khg, _, _ = ts
    xr = np.empty(3)
    xc = np.empty(3)
    gam = np.empty(3)
    for c in range(c0, c1):
        blk = out[c]
        blk[:, :] = 0.0
        for m in range(-1, nbr_ptr[c + 1] - nbr_ptr[c]):
            if m < 0:
                a = c
                w = wself[c]
            else:
                a = nbr_idx[nbr_ptr[c] + m]
                w = wpair[rev[nbr_ptr[c] + m]]
            aa = atan[a]
            s = -svol[a]
            for i in range(3):
                for k in range(3):
                    acc = 0.0
                    for j in range(3):
                        for ll in range(3):
                            acc += aa[i, j, k, ll] * w[j] * w[ll]
                    blk[i, k] += s * acc
        if not with_hg:
            continue
        for p in range(nbr_ptr[c], nbr_ptr[c + 1]):
            b = nbr_idx[p]
            for i in range(3):
                xr[i] = x3[b, i] - x3[c, i]
                du = u3[b, i] - u3[c, i]
                xc[i] = xr[i] + du
                gam[i] = -du
            for i in range(3):
                for j in range(3):
                    gam[i] += 0.5 * (hgrad[c, i, j] + hgrad[b, i, j]) * xr[j]
            r2 = xc[0] * xc[0] + xc[1] * xc[1] + xc[2] * xc[2]
            if r2 == 0.0:
                continue
            k = khg[p]
            g = gam[0] * xc[0] + gam[1] * xc[1] + gam[2] * xc[2]
            wa = wself[c]
            wb = wpair[rev[p]]  # w_bc: the weight of c in the stencil of b
            sx = -0.5 * k / r2 * ((wa[0] + wb[0]) * xr[0] + (wa[1] + wb[1]) * xr[1] + (wa[2] + wb[2]) * xr[2])
            for i in range(3):
                for j in range(3):
                    md = -(k / r2) * (-xc[i] * xc[j] + xc[i] * gam[j] - 2.0 * g * xc[i] * xc[j] / r2)
                    if i == j:
                        md -= (k / r2) * g
                    blk[i, j] += sx * xc[i] * xc[j] - md


@njit(cache=True)
def _jv_rows(r0, r1, ts, u3, atan, hgrad, v3, dh, dp, out, stage):
    """Stage 0: :func:`_jv_stress_rows`; stage 1: :func:`_jv_force_rows` (rows r0..r1).

    ts : the fields of a :class:`TangentStencil`; v3 : (N, 3) the vector v [m]; dh, dp : (N, 3, 3) scratch, written
    by stage 0 and read by stage 1; out : (N, 3) J v [N], written by stage 1.
    """
    if stage == 0:
        _jv_stress_rows(r0, r1, ts, atan, v3, dh, dp)
    else:
        _jv_force_rows(r0, r1, ts, u3, hgrad, v3, dh, dp, out)


def _jv_pass(nchunk, ts, u3, atan, hgrad, v3, dh, dp, out, stage):
    """:func:`_jv_rows` over all rows in ``nchunk`` row blocks (stage 1 reads what stage 0 wrote)."""
    n = u3.shape[0]
    for c in prange(nchunk):
        _jv_rows(c * n // nchunk, (c + 1) * n // nchunk, ts, u3, atan, hgrad, v3, dh, dp, out, stage)


def _diag_block_pass(nchunk, ts, u3, atan, hgrad, out):
    """:func:`_diag_block_rows` over all rows in ``nchunk`` row blocks."""
    n = u3.shape[0]
    for c in prange(nchunk):
        _diag_block_rows(c * n // nchunk, (c + 1) * n // nchunk, ts, u3, atan, hgrad, out)


# each a (parallel, serial) pair of drivers (:mod:`..core.parallel`); :func:`.tlsph._run_rows` picks one
_jv_pass = parallel_and_serial(_jv_pass)
_diag_block_pass = parallel_and_serial(_diag_block_pass)
