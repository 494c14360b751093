"""Reduced-dimension SPH shell of a flat strip: mid-surface particles with directors (docs/theory/sph.md §4).

Kinematics (Uflyand–Mindlin, total Lagrangian, finite rotations). Particle a sits on the reference mid-plane at
X_a = (X, Y) with area A_a; its state is the current mid-surface position x_a (3) and the director d_a (3; the
reference director is ẑ). Corrected SPH gradients in the reference plane [BonetLok1999]
(:func:`..core.gradients.corrected_gradients`)

    c_ab = A_b M_a⁻ᵀ ∇_a W_ab,   M_a = Σ_b A_b (X_b − X_a) ⊗ ∇_a W_ab,   c_aa = −Σ_b c_ab,
    G_a = Σ_b x_b ⊗ c_ab (3×2, ∂x/∂X),   H_a = Σ_b d_b ⊗ c_ab (3×2, ∂d/∂X),

are exact for linear fields. At the through-thickness point ζ the deformation gradient is F(ζ) = [G + ζH | d]
(columns f₁, f₂, f₃) and the Green–Lagrange strains are

    E11 = ½(f₁·f₁ − 1), E22 = ½(f₂·f₂ − 1), γ12 = f₁·f₂   (membrane + bending, plane stress, J2 plastic),
    γ13 = f₁·f₃, γ23 = f₂·f₃                            (transverse shear, elastic, κ_s G with κ_s = 5/6),
    E33 = ½(f₃·f₃ − 1)                                   (director stretch, elastic penalty with modulus E).

Stored energy Π = Σ_a A_a ∫ W dζ (Gauss–Lobatto rule in ζ, so the top and bottom surfaces are integration
points), W = ½ (e_m − e_p)ᵀ C_ps (e_m − e_p) + ½ κ_s G (γ13² + γ23²) + ½ E E33², with plane-stress Hooke C_ps
and the plane-stress J2 return mapping of :mod:`..core.plasticity` (small strain, large rotation: a rigid motion gives
zero stress). The second Piola–Kirchhoff stress S and its tangent give the exact gradient and Hessian of Π with
respect to (x, d) — the residual and the Newton tangent are consistent.

Hourglass control (the collocated SPH gradient does not see saw-tooth modes) by two penalties that vanish for
smooth fields and keep the tangent on the 2-ring stencil:

- in-plane, after Ganzenmüller2015 projected on the bond: δ_ab = (u_ab − G_a X_ba)·(G_a X_ba)/|X_ba|²,
  u_ab = x_b − x_a; energy ½ α_m (E t/(1 − ν²)) A_a Σ_b A_b W_ab δ_ab²;
- out-of-plane: κ_ab = u_ab·(d_a + d_b)/|X_ba|² (zero for any quadratic, or circular, surface with normal
  directors — the trapezoidal rule); energy ½ α_b D A_a Σ_b A_b W_ab κ_ab², D = E t³/(12(1 − ν²)).

References
----------
[BonetLok1999] J. Bonet, T.-S. L. Lok, CMAME 180 (1999) 97–115.
[Ganzenmuller2015] G. C. Ganzenmüller, CMAME 286 (2015) 87–106 (arXiv:1410.7221).
[Wu2023] D. Wu, C. Zhang, X. Tang, X. Hu, "An essentially non-hourglass formulation for total Lagrangian
    smoothed particle hydrodynamics" (CMAME 2023) and C. Zhang et al., "A reduced-dimensional SPH formulation
    for quasi-static and dynamic analyses of plate and shell structures" (SPHinXsys thin_structure_dynamics).
[SimoTaylor1986] J. C. Simo, R. L. Taylor, IJNME 22 (1986) 649–670 (plane-stress return, :mod:`..core.plasticity`).

>>> xi, w = lobatto_rule(5)
>>> [round(float(v), 6) for v in xi], round(float(w.sum()), 12)
([-1.0, -0.654654, 0.0, 0.654654, 1.0], 2.0)
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np
from numba import njit, prange

from ..core.parallel import parallel_and_serial
from ..core.plasticity import OK, return_map_plane_stress, tangent_plane_stress

PLASTIC_FAILED = 2  # the plane-stress return mapping did not converge at some point

# layout of the material vector passed to the kernels
M_E, M_NU, M_G, M_KSG, M_E33, M_SY, M_T, M_KM, M_KB, M_PLASTIC = range(10)
N_MAT = 10


def lobatto_rule(n: int):
    """Gauss–Lobatto points ξ ∈ [−1, 1] (ends included) and weights for n ≥ 3 points.

    Exact for polynomials of degree 2n − 3; the ends make the surfaces (ζ = ±t/2) integration points.
    """
    if int(n) != n or n < 3:
        raise ValueError(f"n_thickness_points must be an integer ≥ 3, got {n!r}")
    n = int(n)
    c = np.zeros(n)
    c[-1] = 1.0
    inner = np.sort(np.polynomial.legendre.legroots(np.polynomial.legendre.legder(c)))
    xi = np.concatenate([[-1.0], inner, [1.0]])
    pn = np.polynomial.legendre.legval(xi, c)
    w = 2.0 / (n * (n - 1) * pn**2)
    return xi, w


# f-component → q-component maps of :func:`_particle_main` (module constants: no allocation per particle)
_FIRST = (0, 1, 2, 3, 4, 5, 12, 13, 14)
_SECOND = (6, 7, 8, 9, 10, 11, -1, -1, -1)


@njit(cache=True)
def _gather_q(a, ptr, idx, coef, u, w, q):
    """q = (G[:,0] − e₁, G[:,1] − e₂, H[:,0], H[:,1], d_a − e₃) of particle a (15,) [-].

    From the displacements u = x − X and director changes w = d − ẑ, so that small strains keep their
    precision (Σ_b X_b ⊗ c_ab = I holds analytically, not to round-off).
    """
    q[:] = 0.0
    for p in range(ptr[a], ptr[a + 1]):
        b = idx[p]
        c0 = coef[p, 0]
        c1 = coef[p, 1]
        for i in range(3):
            q[i] += u[b, i] * c0
            q[3 + i] += u[b, i] * c1
            q[6 + i] += w[b, i] * c0
            q[9 + i] += w[b, i] * c1
    for i in range(3):
        q[12 + i] = w[a, i]


@njit(cache=True)
def _point(q, zeta, ep_old, mat, f, e, s, ep_new):
    """Strains e (6), stress s (6) and new plastic strain at one through-thickness point.

    f : (3, 3) written, columns f₁, f₂, f₃ as rows f[0], f[1], f[2].
    Returns (Δε̄_p [-], Δγ [1/Pa], status).
    """
    v = f  # first f_i − e_i, the displacement-gradient part (f itself: no allocation per point), then f
    for i in range(3):
        v[0, i] = q[i] + zeta * q[6 + i]
        v[1, i] = q[3 + i] + zeta * q[9 + i]
        v[2, i] = q[12 + i]
    # E_ij = ½(f_i·f_j − δ_ij) = ½(v_ij + v_ji + v_i·v_j), written without the cancellation of f·f − 1
    e[0] = v[0, 0] + 0.5 * (v[0, 0] ** 2 + v[0, 1] ** 2 + v[0, 2] ** 2)
    e[1] = v[1, 1] + 0.5 * (v[1, 0] ** 2 + v[1, 1] ** 2 + v[1, 2] ** 2)
    e[2] = v[0, 1] + v[1, 0] + v[0, 0] * v[1, 0] + v[0, 1] * v[1, 1] + v[0, 2] * v[1, 2]
    e[3] = v[0, 2] + v[2, 0] + v[0, 0] * v[2, 0] + v[0, 1] * v[2, 1] + v[0, 2] * v[2, 2]
    e[4] = v[1, 2] + v[2, 1] + v[1, 0] * v[2, 0] + v[1, 1] * v[2, 1] + v[1, 2] * v[2, 2]
    e[5] = v[2, 2] + 0.5 * (v[2, 0] ** 2 + v[2, 1] ** 2 + v[2, 2] ** 2)
    for j in range(3):
        f[j, j] += 1.0
    young, nu, sy = mat[M_E], mat[M_NU], mat[M_SY]
    dep, dgam, status = 0.0, 0.0, OK
    if mat[M_PLASTIC] > 0.0:
        dep, dgam, status = return_map_plane_stress(e[:3], ep_old, young, nu, sy, s[:3], ep_new)
    else:
        c = young / (1.0 - nu * nu)
        e11, e22, g12 = e[0] - ep_old[0], e[1] - ep_old[1], e[2] - ep_old[2]
        s[0] = c * (e11 + nu * e22)
        s[1] = c * (e22 + nu * e11)
        s[2] = mat[M_G] * g12
        ep_new[:] = ep_old
    s[3] = mat[M_KSG] * e[3]
    s[4] = mat[M_KSG] * e[4]
    s[5] = mat[M_E33] * e[5]
    return dep, dgam, status


@njit(cache=True)
def _elastic_energy_density(e, ep, mat):
    """W of the elastic part at one point [J/m³] (the stored energy, plastic strain ep)."""
    young, nu = mat[M_E], mat[M_NU]
    c = young / (1.0 - nu * nu)
    e11, e22, g12 = e[0] - ep[0], e[1] - ep[1], e[2] - ep[2]
    w = 0.5 * c * (e11 * e11 + 2.0 * nu * e11 * e22 + e22 * e22) + 0.5 * mat[M_G] * g12 * g12
    return w + 0.5 * mat[M_KSG] * (e[3] ** 2 + e[4] ** 2) + 0.5 * mat[M_E33] * e[5] ** 2


@njit(cache=True)
def _df_from_stress(f, s, df):
    """∂W/∂f_i = Σ_j S_ij f_j with S = [[s0, s2, s3], [s2, s1, s4], [s3, s4, s5]] (2nd Piola–Kirchhoff)."""
    for i in range(3):
        df[0, i] = s[0] * f[0, i] + s[2] * f[1, i] + s[3] * f[2, i]
        df[1, i] = s[2] * f[0, i] + s[1] * f[1, i] + s[4] * f[2, i]
        df[2, i] = s[3] * f[0, i] + s[4] * f[1, i] + s[5] * f[2, i]


@njit(cache=True)
def _hess_f(f, s, c6, hf, bf):
    """∂²W/∂f² (9×9): Bᵀ C B + S_ij I (geometric stiffness); B = ∂e/∂f (6×9)."""
    bf[:, :] = 0.0  # (6, 9) work array
    for i in range(3):
        bf[0, i] = f[0, i]
        bf[1, 3 + i] = f[1, i]
        bf[2, i] = f[1, i]
        bf[2, 3 + i] = f[0, i]
        bf[3, i] = f[2, i]
        bf[3, 6 + i] = f[0, i]
        bf[4, 3 + i] = f[2, i]
        bf[4, 6 + i] = f[1, i]
        bf[5, 6 + i] = f[2, i]
    hf[:, :] = 0.0
    for k in range(6):
        for m in range(6):
            c = c6[k, m]
            if c == 0.0:
                continue
            for i in range(9):
                bki = bf[k, i]
                if bki == 0.0:
                    continue
                for j in range(9):
                    hf[i, j] += c * bki * bf[m, j]
    sm = np.empty((3, 3))
    sm[0, 0], sm[1, 1], sm[2, 2] = s[0], s[1], s[5]
    sm[0, 1] = sm[1, 0] = s[2]
    sm[0, 2] = sm[2, 0] = s[3]
    sm[1, 2] = sm[2, 1] = s[4]
    for i in range(3):
        for j in range(3):
            for k in range(3):
                hf[3 * i + k, 3 * j + k] += sm[i, j]


@njit(cache=True)
def _particle_main(a, q, xi, wq, ep_old, mat, area, want_hess, gq, hq, sig_out, ep_out, dep_out, dgam_out):
    """Through-thickness integral at particle a: energy [J], ∂Π_a/∂q (15) and optionally ∂²Π_a/∂q² (15×15).

    Returns (energy, status); writes the point stresses, plastic strains and increments.
    """
    f = np.empty((3, 3))
    e = np.empty(6)
    s = np.empty(6)
    df = np.empty((3, 3))
    c6 = np.zeros((6, 6))
    hf = np.empty((9, 9))
    # f-component → q-component maps: f_i = q[first] + ζ q[second] (second = −1 for the director)
    first = _FIRST
    second = _SECOND
    cm = np.empty((3, 3))
    bf = np.empty((6, 9))
    half_t = 0.5 * mat[M_T]
    energy = 0.0
    status = OK
    for g in range(xi.shape[0]):
        zeta = half_t * xi[g]
        wgt = area * half_t * wq[g]
        dep, dgam, st = _point(q, zeta, ep_old[g], mat, f, e, s, ep_out[g])
        if st != OK:
            status = PLASTIC_FAILED
        dep_out[g] = dep
        dgam_out[g] = dgam
        for k in range(6):
            sig_out[g, k] = s[k]
        # incremental potential of backward-Euler perfect plasticity: stored energy + σ_y Δε̄_p
        energy += wgt * (_elastic_energy_density(e, ep_out[g], mat) + mat[M_SY] * dep)
        _df_from_stress(f, s, df)
        for i in range(3):
            gq[i] += wgt * df[0, i]
            gq[3 + i] += wgt * df[1, i]
            gq[6 + i] += wgt * zeta * df[0, i]
            gq[9 + i] += wgt * zeta * df[1, i]
            gq[12 + i] += wgt * df[2, i]
        if want_hess:
            if mat[M_PLASTIC] > 0.0:
                tangent_plane_stress(s[:3], dgam, mat[M_E], mat[M_NU], cm)
            else:
                tangent_plane_stress(s[:3], 0.0, mat[M_E], mat[M_NU], cm)
            c6[:3, :3] = cm
            c6[3, 3] = mat[M_KSG]
            c6[4, 4] = mat[M_KSG]
            c6[5, 5] = mat[M_E33]
            _hess_f(f, s, c6, hf, bf)
            for fi in range(9):
                a1, a2 = first[fi], second[fi]
                for fj in range(9):
                    hv = wgt * hf[fi, fj]
                    b1, b2 = first[fj], second[fj]
                    hq[a1, b1] += hv
                    if b2 >= 0:
                        hq[a1, b2] += hv * zeta
                    if a2 >= 0:
                        hq[a2, b1] += hv * zeta
                        if b2 >= 0:
                            hq[a2, b2] += hv * zeta * zeta
    return energy, status


@njit(cache=True)
def _hg_inplane(a, m, ptr, idx, coef, xba, wab, x, q, k_m, want_hess, gq, hq, r, hug, huu):
    """In-plane hourglass term of pair (a, b = idx[ptr[a]+m]); adds to gq (via G) and r (direct).

    x here is the displacement u (n, 3) [m].

    Returns the pair energy [J]; with want_hess writes Hug (∂²e/∂u∂g, 3×3) and Huu (3×3) and adds Hgg to hq.
    """
    p = ptr[a] + m
    b = idx[p]
    X0, X1 = xba[p, 0], xba[p, 1]
    r2 = X0 * X0 + X1 * X1
    k = k_m * wab[p]
    # g = G_a X_ba, e = u_ab − G_a X_ba (from displacements: no cancellation); scalars, no allocation per pair
    dg0 = q[0] * X0 + q[3] * X1
    dg1 = q[1] * X0 + q[4] * X1
    dg2 = q[2] * X0 + q[5] * X1
    e0 = x[b, 0] - x[a, 0] - dg0
    e1 = x[b, 1] - x[a, 1] - dg1
    e2 = x[b, 2] - x[a, 2] - dg2
    g0 = dg0 + X0
    g1 = dg1 + X1
    g2 = dg2
    delta = (e0 * g0 + e1 * g1 + e2 * g2) / r2
    v0, v1, v2 = e0 - g0, e1 - g1, e2 - g2  # r2 · ∂δ/∂g = u − 2g
    for i in range(3):
        gi = g0 if i == 0 else (g1 if i == 1 else g2)
        vi = v0 if i == 0 else (v1 if i == 1 else v2)
        du = k * delta * gi / r2
        dg = k * delta * vi / r2
        r[b, i] += du
        r[a, i] -= du
        gq[i] += dg * X0
        gq[3 + i] += dg * X1
    if want_hess:
        inv = 1.0 / (r2 * r2)
        for i in range(3):
            gi = g0 if i == 0 else (g1 if i == 1 else g2)
            vi = v0 if i == 0 else (v1 if i == 1 else v2)
            for j in range(3):
                gj = g0 if j == 0 else (g1 if j == 1 else g2)
                vj = v0 if j == 0 else (v1 if j == 1 else v2)
                huu[i, j] = k * gi * gj * inv
                hug[i, j] = k * gi * vj * inv
                hgg = k * (vi * vj * inv)
                if i == j:
                    hug[i, j] += k * delta / r2
                    hgg -= 2.0 * k * delta / r2
                hq[i, j] += hgg * X0 * X0
                hq[i, 3 + j] += hgg * X0 * X1
                hq[3 + i, j] += hgg * X1 * X0
                hq[3 + i, 3 + j] += hgg * X1 * X1
    return 0.5 * k * delta * delta


@njit(cache=True)
def _hg_normal(a, b, xba_p, wab_p, x, d, k_b, r, hpair, hv, want_hess):
    """Out-of-plane hourglass term of pair (a, b): κ = u·(d_a + d_b)/|X|², energy ½ k κ² [J].

    x, d here are the displacements u and director changes d − ẑ.

    Adds the gradient to r (x rows 0:3, d rows 3:6); with want_hess writes the 12×12 Hessian over
    (x_a, d_a, x_b, d_b) into hpair (hv: a (6, 6) work array).
    """
    r2 = xba_p[0] ** 2 + xba_p[1] ** 2
    k = k_b * wab_p
    u0 = x[b, 0] - x[a, 0] + xba_p[0]
    u1 = x[b, 1] - x[a, 1] + xba_p[1]
    u2 = x[b, 2] - x[a, 2]
    s0 = d[a, 0] + d[b, 0]
    s1 = d[a, 1] + d[b, 1]
    s2 = d[a, 2] + d[b, 2] + 2.0
    kap = (u0 * s0 + u1 * s1 + u2 * s2) / r2
    for i in range(3):
        si = s0 if i == 0 else (s1 if i == 1 else s2)
        ui = u0 if i == 0 else (u1 if i == 1 else u2)
        du = k * kap * si / r2
        ds = k * kap * ui / r2
        r[b, i] += du
        r[a, i] -= du
        r[a, 3 + i] += ds
        r[b, 3 + i] += ds
    if want_hess:
        u = (u0, u1, u2)
        sv = (s0, s1, s2)
        inv = 1.0 / (r2 * r2)
        # variables v = (u, s); ∂²e/∂v² = k (∇κ∇κᵀ + κ ∇²κ), ∇κ = (s, u)/r², ∇²κ = [[0, I], [I, 0]]/r²
        for i in range(3):  # hv: (6, 6) work array
            for j in range(3):
                hv[i, j] = k * sv[i] * sv[j] * inv
                hv[i, 3 + j] = k * sv[i] * u[j] * inv
                hv[3 + i, j] = k * u[i] * sv[j] * inv
                hv[3 + i, 3 + j] = k * u[i] * u[j] * inv
            hv[i, 3 + i] += k * kap / r2
            hv[3 + i, i] += k * kap / r2
        # (x_a, d_a, x_b, d_b) → (u, s): u = x_b − x_a, s = d_a + d_b
        var = (0, 1, 0, 1)
        sgn = (-1.0, 1.0, 1.0, 1.0)
        for sp in range(4):
            for sq in range(4):
                c = sgn[sp] * sgn[sq]
                for i in range(3):
                    for j in range(3):
                        hpair[3 * sp + i, 3 * sq + j] = c * hv[3 * var[sp] + i, 3 * var[sq] + j]
    return 0.5 * k * kap * kap


@njit(cache=True)
def _scatter_gq(a, ptr, idx, coef, gq, r):
    """r_x[b] += ∂Π/∂G · c_ab, r_d[b] += ∂Π/∂H · c_ab, r_d[a] += ∂Π/∂d_a."""
    for p in range(ptr[a], ptr[a + 1]):
        b = idx[p]
        c0 = coef[p, 0]
        c1 = coef[p, 1]
        for i in range(3):
            r[b, i] += gq[i] * c0 + gq[3 + i] * c1
            r[b, 3 + i] += gq[6 + i] * c0 + gq[9 + i] * c1
    for i in range(3):
        r[a, 3 + i] += gq[12 + i]


class ShellStencil(NamedTuple):
    """What the force and tangent kernels read of a discretisation: fixed once it is built.

    phase_ptr, group_ptr, ids : the active particles (those whose stencil holds a free particle; the others are
        rigid and stress-free) in groups, the groups in phases (:func:`stencil_chunks`): group g is
        ids[group_ptr[g]:group_ptr[g + 1]], run in order on one thread; phase p holds the groups
        phase_ptr[p]..phase_ptr[p + 1] − 1, whose stencils do not overlap, run in parallel; the phases in order.
        Every sum is therefore formed in the same order whatever the thread count (bit-identical results with 1 or
        N threads)
    ptr, idx : CSR stencil, each row starting with the particle itself
    coef : (nnz, 2) corrected gradient weights c_ab [1/m]; xba : (nnz, 2) X_b − X_a [m]; wab : (nnz,) A_b W_ab [-]
    xi, wq : through-thickness rule on [−1, 1]
    mat : material vector (M_*); area : (n,) A_a [m²]
    bm_ptr, bm_idx : for particle a, bm_idx[bm_ptr[a] + m1·M + m2] is the tangent's 6×6 block of (stencil m1,
        stencil m2), or −1 where either particle is fixed
    """

    phase_ptr: np.ndarray
    group_ptr: np.ndarray
    ids: np.ndarray
    ptr: np.ndarray
    idx: np.ndarray
    coef: np.ndarray
    xba: np.ndarray
    wab: np.ndarray
    xi: np.ndarray
    wq: np.ndarray
    mat: np.ndarray
    area: np.ndarray
    bm_ptr: np.ndarray
    bm_idx: np.ndarray


class PointState(NamedTuple):
    """The trial state at the through-thickness points, written by the kernels (n particles, ng points)."""

    sig: np.ndarray  # (n, ng, 6) 2nd Piola–Kirchhoff stress (S11, S22, S12, S13, S23, S33) [Pa]
    ep_new: np.ndarray  # (n, ng, 3) plastic strain (E11, E22, γ12) [-]
    dep: np.ndarray  # (n, ng) equivalent plastic strain increment Δε̄_p [-]
    dgam: np.ndarray  # (n, ng) plastic multiplier Δγ [1/Pa]


@njit(cache=True)
def _forces_one(a, ptr, idx, coef, xba, wab, x, d, xi, wq, ep_old, mat, area, r, sig, ep_new, dep, dgam):
    """Particle a's share of :func:`shell_forces`: adds to r on a's stencil; returns (Π_a, status)."""
    q = np.empty(15)
    gq = np.zeros(15)
    hq = np.zeros((1, 1))
    dummy = np.zeros((3, 3))
    _gather_q(a, ptr, idx, coef, x, d, q)
    energy, status = _particle_main(
        a, q, xi, wq, ep_old[a], mat, area[a], False, gq, hq, sig[a], ep_new[a], dep[a], dgam[a]
    )
    k_m = mat[M_KM] * area[a]
    k_b = mat[M_KB] * area[a]
    for m in range(1, ptr[a + 1] - ptr[a]):
        p = ptr[a] + m
        energy += _hg_inplane(a, m, ptr, idx, coef, xba, wab, x, q, k_m, False, gq, hq, r, dummy, dummy)
        energy += _hg_normal(a, idx[p], xba[p], wab[p], x, d, k_b, r, hq, hq, False)
    _scatter_gq(a, ptr, idx, coef, gq, r)
    return energy, status


@njit(cache=True)
def _sum_parts(e_part, s_part):
    """(Σ_t e_part[t] in the order of t, the last status that is not OK, else OK)."""
    energy = 0.0
    status = OK
    for t in range(e_part.size):
        energy += e_part[t]
        if s_part[t] != OK:
            status = s_part[t]
    return energy, status


def shell_forces(st, x, d, ep_old, r, pts):
    """Internal forces r = ∂Π/∂(x, d) (n, 6) [N, N·m] and the incremental potential Π [J].

    Π = stored elastic energy (with hourglass terms) + σ_y Σ Δε̄_p V, whose gradient is the internal force of the
    backward-Euler return mapping; for an elastic step it is the stored energy.

    st : a :class:`ShellStencil` (the groups and phases of the active particles, the stencil and the material), best
        as a plain tuple of its fields (``ShellDiscretisation.kernel_stencil``): numba's dispatcher types a tuple of
        arrays in C and a NamedTuple in Python, 10 µs a call (8 % of the forces of a 72-particle shell)
    x, d : (n, 3) displacements x − X [m] and director changes d − ẑ [-]
    ep_old : (n, ng, 3) committed plastic strain
    r : (n, 6) written; pts : the fields of a :class:`PointState` (a tuple), written (the trial point state)

    Returns (Π, status). ``shell_forces_serial`` is the same body on one thread (:mod:`..core.parallel`).
    """
    r[:, :] = 0.0
    # the fields taken out once: taking them out per particle (a reference count per array and particle) made
    # the forces 8 % slower at 250 µm
    phase_ptr, group_ptr, ids, ptr, idx, coef, xba, wab, xi, wq, mat, area, _, _ = st
    sig, ep_new, dep, dgam = pts
    n_act = ids.size
    e_part = np.zeros(n_act)
    s_part = np.zeros(n_act, dtype=np.int64)
    for ph in range(phase_ptr.size - 1):
        first = phase_ptr[ph]
        for gl in prange(phase_ptr[ph + 1] - first):
            g = first + gl
            for t in range(group_ptr[g], group_ptr[g + 1]):
                ea, sa = _forces_one(
                    ids[t], ptr, idx, coef, xba, wab, x, d, xi, wq, ep_old, mat, area, r, sig, ep_new, dep, dgam
                )
                e_part[t] = ea
                s_part[t] = sa
    return _sum_parts(e_part, s_part)


shell_forces, shell_forces_serial = parallel_and_serial(shell_forces)


@njit(cache=True)
def _add_btkb(a, ptr, coef, hq, kl):
    """kl += Bᵀ hq B, B = ∂q/∂(x_m, d_m) over particle a's stencil (local m: x rows 6m..6m+2, d 6m+3..6m+5).

    x_m,i enters q through G: q[i] (c_m0) and q[3+i] (c_m1); d_m,i through H: q[6+i], q[9+i], and for m = 0
    also d_a itself, q[12+i] (coefficient 1).
    """
    nm = ptr[a + 1] - ptr[a]
    nd = 6 * nm
    tq = np.zeros((15, nd))  # hq B
    for m in range(nm):
        c0 = coef[ptr[a] + m, 0]
        c1 = coef[ptr[a] + m, 1]
        for j in range(3):
            for p in range(15):
                tq[p, 6 * m + j] = c0 * hq[p, j] + c1 * hq[p, 3 + j]
                tq[p, 6 * m + 3 + j] = c0 * hq[p, 6 + j] + c1 * hq[p, 9 + j]
                if m == 0:
                    tq[p, 3 + j] += hq[p, 12 + j]
    for m in range(nm):
        c0 = coef[ptr[a] + m, 0]
        c1 = coef[ptr[a] + m, 1]
        for i in range(3):
            for col in range(nd):
                kl[6 * m + i, col] += c0 * tq[i, col] + c1 * tq[3 + i, col]
                v = c0 * tq[6 + i, col] + c1 * tq[9 + i, col]
                if m == 0:
                    v += tq[12 + i, col]
                kl[6 * m + 3 + i, col] += v


@njit(cache=True)
def _tangent_one(
    a, ptr, idx, coef, xba, wab, x, d, xi, wq, ep_old, mat, area, bm_ptr, bm_idx, kdata, r, sig, ep_new, dep, dgam
):
    """Particle a's share of :func:`shell_tangent`: adds to r and kdata on a's stencil; returns (Π_a, status)."""
    nm = ptr[a + 1] - ptr[a]
    nd = 6 * nm
    q = np.empty(15)
    gq = np.zeros(15)
    hq = np.zeros((15, 15))
    hug = np.empty((3, 3))
    huu = np.empty((3, 3))
    hpair = np.empty((12, 12))
    hv = np.empty((6, 6))
    _gather_q(a, ptr, idx, coef, x, d, q)
    energy, status = _particle_main(
        a, q, xi, wq, ep_old[a], mat, area[a], True, gq, hq, sig[a], ep_new[a], dep[a], dgam[a]
    )
    k_m = mat[M_KM] * area[a]
    k_b = mat[M_KB] * area[a]
    kl = np.zeros((nd, nd))
    for m in range(1, nm):
        p = ptr[a] + m
        energy += _hg_inplane(a, m, ptr, idx, coef, xba, wab, x, q, k_m, True, gq, hq, r, hug, huu)
        # u = x_m − x_0 couples with g = Σ_m2 β_m2 x_m2, β_m2 = c_m2 · X_ba
        for m2 in range(nm):
            beta = coef[ptr[a] + m2, 0] * xba[p, 0] + coef[ptr[a] + m2, 1] * xba[p, 1]
            for i in range(3):
                for j in range(3):
                    hb = hug[i, j] * beta
                    kl[6 * m + i, 6 * m2 + j] += hb
                    kl[i, 6 * m2 + j] -= hb
                    kl[6 * m2 + j, 6 * m + i] += hb
                    kl[6 * m2 + j, i] -= hb
        for i in range(3):
            for j in range(3):
                kl[6 * m + i, 6 * m + j] += huu[i, j]
                kl[i, j] += huu[i, j]
                kl[6 * m + i, j] -= huu[i, j]
                kl[i, 6 * m + j] -= huu[i, j]
        energy += _hg_normal(a, idx[p], xba[p], wab[p], x, d, k_b, r, hpair, hv, True)
        for i in range(6):
            for j in range(6):
                kl[i, j] += hpair[i, j]
                kl[i, 6 * m + j] += hpair[i, 6 + j]
                kl[6 * m + i, j] += hpair[6 + i, j]
                kl[6 * m + i, 6 * m + j] += hpair[6 + i, 6 + j]
    _scatter_gq(a, ptr, idx, coef, gq, r)
    _add_btkb(a, ptr, coef, hq, kl)
    base = bm_ptr[a]
    for m1 in range(nm):
        for m2 in range(nm):
            blk = bm_idx[base + m1 * nm + m2]
            if blk < 0:
                continue
            for i in range(6):
                for j in range(6):
                    kdata[blk, i, j] += kl[6 * m1 + i, 6 * m2 + j]
    return energy, status


def shell_tangent(st, x, d, ep_old, kdata, r, pts):
    """Internal forces (as :func:`shell_forces`) and the consistent tangent ∂²Π/∂(x, d)² into BSR blocks.

    kdata : (nblocks, 6, 6), zeroed and filled: the blocks of ``st.bm_idx`` (a block is written only by particles
    whose stencils overlap, so the groups of one phase write disjoint blocks). Returns (Π, status);
    ``shell_tangent_serial`` is the same body on one thread (:mod:`..core.parallel`).
    """
    r[:, :] = 0.0
    kdata[:, :, :] = 0.0
    phase_ptr, group_ptr, ids, ptr, idx, coef, xba, wab, xi, wq, mat, area, bm_ptr, bm_idx = st  # see shell_forces
    sig, ep_new, dep, dgam = pts
    n_act = ids.size
    e_part = np.zeros(n_act)
    s_part = np.zeros(n_act, dtype=np.int64)
    for ph in range(phase_ptr.size - 1):
        first = phase_ptr[ph]
        for gl in prange(phase_ptr[ph + 1] - first):
            g = first + gl
            for t in range(group_ptr[g], group_ptr[g + 1]):
                ea, sa = _tangent_one(
                    ids[t], ptr, idx, coef, xba, wab, x, d, xi, wq, ep_old, mat, area, bm_ptr, bm_idx, kdata, r,
                    sig, ep_new, dep, dgam,
                )  # fmt: skip
                e_part[t] = ea
                s_part[t] = sa
    return _sum_parts(e_part, s_part)


shell_tangent, shell_tangent_serial = parallel_and_serial(shell_tangent)


# below this many active particles the parallel kernels are not worth their synchronisation. Measured on 2
# threads against 1 (the two-piece kernels of stencil_chunks): the tangent 1.4–1.8× and the forces
# 1.7–2.3× faster on 672–2 656 active particles, and within the noise (0.9–1.5×) on 36–176. (Kernels ordered by
# nine stencil colours are 1.4× slower on 88.) On one numba thread the serial kernels always run.
PARALLEL_MIN_PARTICLES = 400


def _parallel(n_active):
    """Whether the parallel kernels pay for a shell of ``n_active`` active particles."""
    return n_active >= PARALLEL_MIN_PARTICLES and numba.get_num_threads() > 1


def stencil_chunks(ptr, idx, members, chunks=2):
    """Groups and phases of the force and tangent kernels (:func:`shell_forces`): the tape cut into ``chunks`` pieces.

    The particles are numbered along the tape. ``members`` (sorted) is cut into ``chunks`` contiguous pieces; the
    particles at the start of each piece whose stencil holds a particle that the previous piece's stencils hold
    form that cut's *strip*. Phase 0 runs the pieces less their strips (the cores, whose stencils are then
    disjoint) on one thread each, phase 1 the strips (in parallel where their stencils are disjoint too, else as
    one group). Each thread walks its piece along the tape, so the tangent blocks it adds to stay in cache: the
    tangent is 20 % faster at 250 µm and 28–33 % at 100 µm than in the order of nine stencil colours (each
    colour sweeps all 10.5 MB of blocks at 250 µm; BENCHMARKS.md "Tape shell"). The cuts are placed so that the
    cores are of equal size; where a piece is too short for its core to be clear of the next cores, fewer pieces are
    used. Returns (phase_ptr, group_ptr, ids).

    >>> import numpy as np
    >>> ptr = np.arange(0, 31, 3); idx = np.array([[max(a - 1, 0), a, min(a + 1, 9)] for a in range(10)]).ravel()
    >>> stencil_chunks(ptr, idx, np.arange(10))       # a chain of 10: cores 0–3 and 6–9, strip 4–5
    (array([0, 2, 3]), array([ 0,  4,  8, 10]), array([0, 1, 2, 3, 6, 7, 8, 9, 4, 5]))
    """
    n_all = ptr.size - 1
    members = np.sort(np.asarray(members, dtype=np.int64))
    n = members.size
    owner = np.repeat(np.arange(n_all), np.diff(ptr))

    def touched(sel):
        rows = np.zeros(n_all, dtype=bool)
        rows[sel] = True
        mask = np.zeros(n_all, dtype=bool)
        mask[idx[rows[owner]]] = True
        return mask

    def hits(sel, mask):
        """Which particles of sel have a stencil member in mask."""
        per_row = np.add.reduceat(mask[idx].astype(np.int64), ptr[:-1]) > 0
        return per_row[sel]

    def split(bounds):
        cores, strips = [], []
        for c in range(len(bounds) - 1):
            piece = members[bounds[c] : bounds[c + 1]]
            if c == 0:
                cores.append(piece)
                continue
            hit = hits(piece, touched(members[bounds[c - 1] : bounds[c]]))
            cores.append(piece[~hit])
            strips.append(piece[hit])
        return cores, strips

    def disjoint(groups):
        count = np.zeros(n_all, dtype=np.int64)
        for g in groups:
            count += touched(g)
        return bool(np.all(count <= 1))

    pieces = max(1, int(chunks))
    while pieces > 1:
        bounds = [round(c * n / pieces) for c in range(pieces + 1)]
        _, strips = split(bounds)
        core = (n - sum(st.size for st in strips)) / pieces  # rebalance: piece c holds a core and its strip
        sizes = [core] + [core + st.size for st in strips]
        bounds = [0] + [int(round(v)) for v in np.cumsum(sizes)]
        bounds[-1] = n
        cores, strips = split(bounds)
        if all(c.size > 0 for c in cores) and disjoint(cores):
            break
        pieces -= 1
    if pieces == 1:
        return np.array([0, 1]), np.array([0, n]), members
    strips = [st for st in strips if st.size]
    strip_groups = strips if disjoint(strips) else [np.concatenate(strips)]
    groups = cores + strip_groups
    group_ptr = np.zeros(len(groups) + 1, dtype=np.int64)
    group_ptr[1:] = np.cumsum([g.size for g in groups])
    phase_ptr = np.array([0, len(cores), len(groups)], dtype=np.int64)
    return phase_ptr, group_ptr, np.concatenate(groups)


class ShellDiscretisation:
    """Reference stencils, weights and material of a flat shell; evaluates forces and tangents.

    Parameters
    ----------
    X : (n, 2) float — reference mid-plane positions [m]
    area : (n,) float — particle areas A_a [m²]
    fixed : (n,) bool — particles whose position and director are fixed (clips)
    thickness : float — shell thickness t [m]
    youngs_modulus, poisson_ratio, yield_stress : E [Pa], ν [-], σ_y [Pa]
    h : float — smoothing length [m]; kernel : a :class:`..core.kernels.Kernel`
    n_points : int — through-thickness Gauss–Lobatto points (≥ 3)
    alpha_membrane, alpha_bending : hourglass coefficients [-] (module docstring)
    plastic : bool — J2 plasticity on (else linear elastic plane stress)
    shear_correction : float — κ_s [-] (5/6, Mindlin)
    kernel_chunks : int — pieces of the tape the force and tangent kernels run in parallel (:func:`stencil_chunks`;
        fixed here, not by the thread count, so that results are bit-identical on any number of threads)
    """

    def __init__(
        self,
        X,
        area,
        fixed,
        thickness,
        youngs_modulus,
        poisson_ratio,
        yield_stress,
        h,
        kernel,
        n_points=5,
        alpha_membrane=0.1,
        alpha_bending=0.1,
        plastic=True,
        shear_correction=5.0 / 6.0,
        kernel_chunks=2,
    ):
        from ..core.gradients import corrected_gradients, pair_kernel
        from ..core.neighbours import find_neighbours

        X = np.ascontiguousarray(X, dtype=float)
        n = X.shape[0]
        self.n = n
        self.X = X
        self.area = np.ascontiguousarray(area, dtype=float)
        self.fixed = np.asarray(fixed, dtype=bool)
        self.thickness = float(thickness)
        self.h = float(h)
        nb = find_neighbours(X, kernel.support(h))
        counts = nb.counts() + 1
        ptr = np.zeros(n + 1, dtype=np.int64)
        ptr[1:] = np.cumsum(counts)
        idx = np.empty(ptr[-1], dtype=np.int64)
        owner = np.repeat(np.arange(n), counts)
        first = ptr[:-1]
        idx[first] = np.arange(n)
        rest = np.ones(ptr[-1], dtype=bool)
        rest[first] = False
        idx[rest] = nb.nbr_idx
        xba = X[idx] - X[owner]
        w, gradw = pair_kernel(X, nb, h, kernel, dim=2)  # on the pairs of nb: the stencil less its self entries
        wab = np.zeros(ptr[-1])
        wab[rest] = w * self.area[nb.nbr_idx]
        coef = np.zeros((ptr[-1], 2))  # c_ab = A_b M_a⁻ᵀ ∇_a W_ab (module docstring), c_aa = −Σ_b c_ab
        coef[rest] = corrected_gradients(X, self.area, nb, gradw)
        coef[first] = -np.add.reduceat(np.where(rest[:, None], coef, 0.0), first, axis=0)
        self.ptr, self.idx, self.owner = ptr, idx, owner
        self.coef = np.ascontiguousarray(coef)
        self.xba = np.ascontiguousarray(xba)
        self.wab = np.ascontiguousarray(wab)
        free = ~self.fixed
        has_free = np.zeros(n, dtype=bool)
        np.logical_or.at(has_free, owner, free[idx])
        self.active = np.flatnonzero(has_free).astype(np.int64)
        self.phase_ptr, self.group_ptr, self.group_ids = stencil_chunks(ptr, idx, self.active, kernel_chunks)
        self.xi, self.wq = lobatto_rule(n_points)
        self.n_points = int(n_points)
        nu = float(poisson_ratio)
        young = float(youngs_modulus)
        t = self.thickness
        mat = np.zeros(N_MAT)
        mat[M_E], mat[M_NU], mat[M_G] = young, nu, young / (2.0 * (1.0 + nu))
        mat[M_KSG] = shear_correction * mat[M_G]
        mat[M_E33] = young
        mat[M_SY] = float(yield_stress)
        mat[M_T] = t
        mat[M_KM] = alpha_membrane * young * t / (1.0 - nu * nu)
        mat[M_KB] = alpha_bending * young * t**3 / (12.0 * (1.0 - nu * nu))
        mat[M_PLASTIC] = 1.0 if plastic else 0.0
        self.mat = mat
        self._build_pattern()
        self.stencil = ShellStencil(
            self.phase_ptr, self.group_ptr, self.group_ids, self.ptr, self.idx, self.coef, self.xba, self.wab,
            self.xi, self.wq, self.mat, self.area, self.bm_ptr, self.bm_idx,
        )  # fmt: skip
        self.kernel_stencil = tuple(self.stencil)  # as the kernels take it (:func:`shell_forces`)

    def _build_pattern(self):
        """BSR pattern of the free particles' 6×6 blocks and the stencil → block map."""
        n = self.n
        free_index = np.full(n, -1, dtype=np.int64)
        free_ids = np.flatnonzero(~self.fixed)
        free_index[free_ids] = np.arange(free_ids.size)
        self.free_ids, self.free_index = free_ids, free_index
        nf = free_ids.size
        sizes = np.diff(self.ptr)
        bm_ptr = np.zeros(n + 1, dtype=np.int64)
        bm_ptr[1:] = np.cumsum(np.where(np.isin(np.arange(n), self.active), sizes**2, 0))
        keys = np.full(bm_ptr[-1], -1, dtype=np.int64)
        for a in self.active:
            st = free_index[self.idx[self.ptr[a] : self.ptr[a + 1]]]
            k = (st[:, None] * nf + st[None, :]).ravel()
            ok = (st[:, None] >= 0) & (st[None, :] >= 0)
            keys[bm_ptr[a] : bm_ptr[a + 1]] = np.where(ok.ravel(), k, -1)
        valid = keys >= 0
        uniq, inv = np.unique(keys[valid], return_inverse=True)
        bm_idx = np.full(keys.size, -1, dtype=np.int64)
        bm_idx[valid] = inv
        self.bm_ptr, self.bm_idx = bm_ptr, bm_idx
        rows, cols = uniq // nf, uniq % nf
        self.bsr_indices = cols.astype(np.int32)
        self.bsr_indptr = np.zeros(nf + 1, dtype=np.int32)
        np.add.at(self.bsr_indptr, rows + 1, 1)
        self.bsr_indptr = np.cumsum(self.bsr_indptr).astype(np.int32)
        self.n_blocks = uniq.size

    def new_point_arrays(self):
        """Zeroed per-point arrays, a :class:`PointState`: sig (n, ng, 6), ep_new (n, ng, 3), dep (n, ng),
        dgam (n, ng)."""
        ng = self.n_points
        return PointState(
            np.zeros((self.n, ng, 6)),
            np.zeros((self.n, ng, 3)),
            np.zeros((self.n, ng)),
            np.zeros((self.n, ng)),
        )

    def positions(self, u, w):
        """(x, d): positions X + u (n, 3) [m] and directors ẑ + w (n, 3) [-]."""
        x = np.array(u, dtype=float)
        x[:, :2] += self.X
        d = np.array(w, dtype=float)
        d[:, 2] += 1.0
        return x, d

    def forces(self, u, w, ep_old, out=None):
        """Internal forces (n, 6), energy Π [J], status and the trial point state (a :class:`PointState`).

        u : (n, 3) displacements [m]; w : (n, 3) director changes d − ẑ [-] (the state is kept as increments
        from the reference so that small strains keep their precision).
        """
        r = np.empty((self.n, 6)) if out is None else out
        pts = self.new_point_arrays()
        kernel = shell_forces if _parallel(self.group_ids.size) else shell_forces_serial
        energy, status = kernel(self.kernel_stencil, u, w, ep_old, r, tuple(pts))
        return r, energy, status, pts

    def tangent(self, u, w, ep_old):
        """As :meth:`forces`, plus the tangent over the free particles' DOFs as a scipy BSR matrix (6 per particle)."""
        import scipy.sparse as sp

        r = np.empty((self.n, 6))
        pts = self.new_point_arrays()
        kdata = np.empty((self.n_blocks, 6, 6))
        kernel = shell_tangent if _parallel(self.group_ids.size) else shell_tangent_serial
        energy, status = kernel(self.kernel_stencil, u, w, ep_old, kdata, r, tuple(pts))
        nf = self.free_ids.size
        k = sp.bsr_matrix((kdata, self.bsr_indices, self.bsr_indptr), shape=(6 * nf, 6 * nf))
        return r, energy, status, pts, k
