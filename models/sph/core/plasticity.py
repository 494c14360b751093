"""J2 (von Mises) elastic–perfectly-plastic material: radial return in 3-D and in plane stress.

Hooke's law with 2G (docs/design.md §1: the seed prints G): σ = λ tr(ε_e) I + 2G ε_e, ε_e = ε − ε_p.
Von Mises stress σ_eq = √(3/2 s:s), s = dev σ (no sum outside the root; docs/design.md §1).

3-D return [Wilkins1964; SimoHughes1998 §3.3, box 3.1 with H = 0]:
  trial s_tr = 2G dev(ε − ε_p,n); if q_tr = √(3/2 s_tr:s_tr) > σ_y then s = s_tr σ_y/q_tr,
  Δε_p = (s_tr − s)/(2G), Δε̄_p = (q_tr − σ_y)/(3G).
  Consistent tangent: C = K 1⊗1 + 2G β (I_dev − n⊗n), β = σ_y/q_tr, n = s_tr/|s_tr|.

Plane stress return [SimoTaylor1986; SimoHughes1998 §3.4; docs/theory/sph.md §2.3]: Voigt (σ11, σ22, σ12),
engineering strain (ε11, ε22, γ12). With P = ⅓[[2, −1, 0], [−1, 2, 0], [0, 0, 6]], σᵀPσ = ⅔ σ_eq²;
σ(Δγ) = Ξ(Δγ) (ε − ε_p,n), Ξ = (C⁻¹ + Δγ P)⁻¹, which is diagonal in the basis σ_A = (σ11+σ22)/√2,
σ_B = (σ22−σ11)/√2, σ12: σ_A = σ_A^tr/(1 + ΔγE/(3(1−ν))), σ_B = σ_B^tr/(1 + 2GΔγ), σ12 = σ12^tr/(1 + 2GΔγ).
Δγ ≥ 0 solves ½σ_A² + (3/2)σ_B² + 3σ12² = σ_y² (convex, decreasing: Newton from 0 converges monotonically).
Δε_p = Δγ P σ, Δε̄_p = ⅔ σ_y Δγ (plastic work σ:Δε_p = σ_y Δε̄_p).
Consistent tangent: C = Ξ − (ΞPσ)(ΞPσ)ᵀ / (σᵀPΞPσ).

Stress and strain tensors are symmetric 3×3 arrays; the plane-stress kernels take Voigt 3-vectors.

References
----------
[Wilkins1964] M. L. Wilkins, Methods Comput. Phys. 3 (1964) 211–263.
[SimoTaylor1986] J. C. Simo, R. L. Taylor, IJNME 22 (1986) 649–670.
[SimoHughes1998] J. C. Simo, T. J. R. Hughes, *Computational Inelasticity*, Springer (1998).

>>> import numpy as np
>>> s = np.diag([900e6, 0.0, 0.0])
>>> round(von_mises(s) / 1e6, 6)
900.0
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from ...common.errors import ModelInputError

OK = 0
NO_CONVERGENCE = 1  # the plane-stress scalar Newton did not converge

_SQRT2 = math.sqrt(2.0)


@njit(cache=True)
def von_mises_3d(s):
    """σ_eq = √(3/2 s:s) of the deviator of the 3×3 stress ``s`` [Pa]."""
    p = (s[0, 0] + s[1, 1] + s[2, 2]) / 3.0
    acc = 0.0
    for i in range(3):
        for j in range(3):
            d = s[i, j] - (p if i == j else 0.0)
            acc += d * d
    return math.sqrt(1.5 * acc)


@njit(cache=True, parallel=True)
def von_mises_many(s, out):
    """Batch of :func:`von_mises_3d` over (N, 3, 3) stresses [Pa] into ``out`` (N,) [Pa]."""
    for a in prange(s.shape[0]):
        out[a] = von_mises_3d(s[a])


def von_mises(s):
    """Von Mises stress [Pa] of one (3, 3) stress or of an (N, 3, 3) stack [Pa]."""
    s = np.ascontiguousarray(np.asarray(s, dtype=float))
    if s.shape[-2:] != (3, 3):
        raise ModelInputError(f"stress must have shape (..., 3, 3), got {s.shape}")
    flat = s.reshape(-1, 3, 3)
    out = np.empty(flat.shape[0])
    von_mises_many(flat, out)
    return float(out[0]) if s.ndim == 2 else out.reshape(s.shape[:-2])


@njit(cache=True)
def return_map_3d(eps, eps_p_old, lam, mu, sigma_y, sig_out, eps_p_out):
    """J2 radial return at one point in 3-D.

    Parameters
    ----------
    eps : (3, 3) total small strain [-]
    eps_p_old : (3, 3) committed plastic strain [-]
    lam, mu : Lamé λ, G [Pa]
    sigma_y : yield stress [Pa] (``inf`` for elastic)
    sig_out : (3, 3) stress written [Pa]
    eps_p_out : (3, 3) updated plastic strain written [-]

    Returns Δε̄_p, the equivalent plastic strain increment [-] (0 if elastic).
    """
    tr = 0.0
    for i in range(3):
        tr += eps[i, i] - eps_p_old[i, i]
    k_bulk = lam + 2.0 * mu / 3.0
    ss = 0.0
    for i in range(3):
        for j in range(3):
            e = eps[i, j] - eps_p_old[i, j]
            sd = 2.0 * mu * (e - (tr / 3.0 if i == j else 0.0))
            sig_out[i, j] = sd
            ss += sd * sd
    q_tr = math.sqrt(1.5 * ss)
    scale = 1.0
    dep = 0.0
    if q_tr > sigma_y:
        scale = sigma_y / q_tr
        dep = (q_tr - sigma_y) / (3.0 * mu)
    for i in range(3):
        for j in range(3):
            sd = sig_out[i, j]
            eps_p_out[i, j] = eps_p_old[i, j] + (1.0 - scale) * sd / (2.0 * mu)
            sig_out[i, j] = scale * sd
        sig_out[i, i] += k_bulk * tr
    return dep


@njit(cache=True)
def tangent_3d(eps, eps_p_old, lam, mu, sigma_y, c_out):
    """Consistent (algorithmic) tangent dσ/dε of :func:`return_map_3d`, Voigt 6×6 [Pa].

    Voigt order (11, 22, 33, 23, 13, 12) with engineering shear strains (γ23 = 2ε23 ...).
    """
    tr = 0.0
    for i in range(3):
        tr += eps[i, i] - eps_p_old[i, i]
    s = np.empty((3, 3))
    ss = 0.0
    for i in range(3):
        for j in range(3):
            s[i, j] = 2.0 * mu * (eps[i, j] - eps_p_old[i, j] - (tr / 3.0 if i == j else 0.0))
            ss += s[i, j] * s[i, j]
    q_tr = math.sqrt(1.5 * ss)
    k_bulk = lam + 2.0 * mu / 3.0
    beta = 1.0
    plastic = q_tr > sigma_y
    if plastic:
        beta = sigma_y / q_tr
    vi = (0, 1, 2, 1, 0, 0)
    vj = (0, 1, 2, 2, 2, 1)
    norm = math.sqrt(ss) if ss > 0.0 else 1.0
    for p in range(6):
        for q in range(6):
            # I_dev acting on engineering strain: ε_kl from γ: factor ½ for shear columns
            idev = 0.0
            if p == q:
                idev = 1.0 if p < 3 else 0.5
            if p < 3 and q < 3:
                idev -= 1.0 / 3.0
            c = k_bulk * (1.0 if (p < 3 and q < 3) else 0.0) + 2.0 * mu * beta * idev
            if plastic:
                c -= 2.0 * mu * beta * (s[vi[p], vj[p]] / norm) * (s[vi[q], vj[q]] / norm)
            c_out[p, q] = c
    return 0


@njit(cache=True, parallel=True)
def return_map_3d_many(eps, eps_p_old, lam, mu, sigma_y, sig_out, eps_p_out, deps_out):
    """Batch of :func:`return_map_3d` over (N, 3, 3) arrays; Δε̄_p into ``deps_out`` (N,)."""
    for a in prange(eps.shape[0]):
        deps_out[a] = return_map_3d(eps[a], eps_p_old[a], lam, mu, sigma_y, sig_out[a], eps_p_out[a])


@njit(cache=True)
def return_map_plane_stress(eps, eps_p_old, young, nu, sigma_y, sig_out, eps_p_out):
    """J2 return mapping in plane stress at one point (module docstring) [SimoTaylor1986].

    Parameters
    ----------
    eps : (3,) total strain (ε11, ε22, γ12) [-]
    eps_p_old : (3,) committed plastic strain (ε11, ε22, γ12) [-]
    young, nu : E [Pa], ν [-]
    sigma_y : yield stress [Pa]
    sig_out : (3,) stress (σ11, σ22, σ12) written [Pa]
    eps_p_out : (3,) updated plastic strain written [-]

    Returns (Δε̄_p [-], Δγ [1/Pa], status).
    """
    c = young / (1.0 - nu * nu)
    mu = young / (2.0 * (1.0 + nu))
    e11 = eps[0] - eps_p_old[0]
    e22 = eps[1] - eps_p_old[1]
    g12 = eps[2] - eps_p_old[2]
    s11 = c * (e11 + nu * e22)
    s22 = c * (e22 + nu * e11)
    s12 = mu * g12
    sa_tr = (s11 + s22) / _SQRT2
    sb_tr = (s22 - s11) / _SQRT2
    phi0 = 0.5 * sa_tr * sa_tr + 1.5 * sb_tr * sb_tr + 3.0 * s12 * s12 - sigma_y * sigma_y
    status = OK
    dgam = 0.0
    if phi0 > 0.0:
        ka = young / (3.0 * (1.0 - nu))
        kb = 2.0 * mu
        converged = False
        for _ in range(100):
            da = 1.0 / (1.0 + ka * dgam)
            db = 1.0 / (1.0 + kb * dgam)
            a2 = sa_tr * sa_tr * da * da
            b2 = (1.5 * sb_tr * sb_tr + 3.0 * s12 * s12) * db * db
            phi = 0.5 * a2 + b2 - sigma_y * sigma_y
            dphi = -a2 * ka * da - 2.0 * b2 * kb * db
            step = -phi / dphi
            dgam += step
            if abs(step) <= 1e-15 * abs(dgam) or abs(phi) <= 1e-14 * sigma_y * sigma_y:
                converged = True
                break
        if not converged:
            status = NO_CONVERGENCE
        da = 1.0 / (1.0 + ka * dgam)
        db = 1.0 / (1.0 + kb * dgam)
        sa = sa_tr * da
        sb = sb_tr * db
        s11 = (sa - sb) / _SQRT2
        s22 = (sa + sb) / _SQRT2
        s12 = s12 * db
    sig_out[0] = s11
    sig_out[1] = s22
    sig_out[2] = s12
    eps_p_out[0] = eps_p_old[0] + dgam * (2.0 * s11 - s22) / 3.0
    eps_p_out[1] = eps_p_old[1] + dgam * (2.0 * s22 - s11) / 3.0
    eps_p_out[2] = eps_p_old[2] + dgam * 2.0 * s12
    return 2.0 / 3.0 * sigma_y * dgam, dgam, status


@njit(cache=True)
def tangent_plane_stress(sig, dgam, young, nu, c_out):
    """Consistent tangent dσ/dε (3×3, Voigt with γ12) [Pa] after :func:`return_map_plane_stress`.

    ``sig`` is the returned stress (3,) [Pa], ``dgam`` the returned Δγ [1/Pa]; Δγ = 0 gives the elastic
    plane-stress matrix.
    """
    mu = young / (2.0 * (1.0 + nu))
    ka = young / (1.0 - nu)  # eigenvalue of C on the A direction
    # Ξ in the (A, B, 12) basis is diagonal: 1/(1/C_i + Δγ P_i), P eigenvalues (1/3, 1, 2) for (A, B, γ12/σ12)
    xa = 1.0 / (1.0 / ka + dgam / 3.0)
    xb = 1.0 / (1.0 / (2.0 * mu) + dgam)
    x12 = 1.0 / (1.0 / mu + 2.0 * dgam)
    r = 1.0 / _SQRT2
    # Ξ in (11, 22, 12): Q diag(xa, xb) Qᵀ on the normal block, Q = [[r, -r], [r, r]] columns (A, B); scalars
    # (no allocation: this runs at every through-thickness point of every shell tangent)
    x11 = r * r * (xa + xb)
    x01 = r * r * (xa - xb)
    c_out[0, 0], c_out[0, 1], c_out[0, 2] = x11, x01, 0.0
    c_out[1, 0], c_out[1, 1], c_out[1, 2] = x01, x11, 0.0
    c_out[2, 0], c_out[2, 1], c_out[2, 2] = 0.0, 0.0, x12
    if dgam > 0.0:
        p0 = (2.0 * sig[0] - sig[1]) / 3.0
        p1 = (2.0 * sig[1] - sig[0]) / 3.0
        p2 = 2.0 * sig[2]
        n0 = x11 * p0 + x01 * p1  # n = Ξ P σ
        n1 = x01 * p0 + x11 * p1
        n2 = x12 * p2
        den = p0 * n0 + p1 * n1 + p2 * n2
        for i in range(3):
            ni = n0 if i == 0 else (n1 if i == 1 else n2)
            for j in range(3):
                nj = n0 if j == 0 else (n1 if j == 1 else n2)
                c_out[i, j] -= ni * nj / den
    return 0


@njit(cache=True, parallel=True)
def return_map_plane_stress_many(eps, eps_p_old, young, nu, sigma_y, sig_out, eps_p_out, deps_out, dgam_out):
    """Batch of :func:`return_map_plane_stress` over (N, 3) arrays; returns the number of failed points."""
    fails = 0
    for a in prange(eps.shape[0]):
        dep, dg, st = return_map_plane_stress(eps[a], eps_p_old[a], young, nu, sigma_y, sig_out[a], eps_p_out[a])
        deps_out[a] = dep
        dgam_out[a] = dg
        if st != OK:
            fails += 1
    return fails


def _check_material(young, nu, sigma_y):
    if not (young > 0 and np.isfinite(young)):
        raise ModelInputError(f"youngs_modulus must be positive in Pa, got {young!r}")
    if not -1.0 < nu < 0.5:
        raise ModelInputError(f"poisson_ratio must be in (-1, 0.5), got {nu!r}")
    if not sigma_y > 0:
        raise ModelInputError(f"yield_stress must be positive in Pa (inf for elastic), got {sigma_y!r}")


def radial_return(eps, eps_p_old, young: float, nu: float, sigma_y: float):
    """3-D J2 return for (N, 3, 3) strains; returns (σ [Pa], ε_p [-], Δε̄_p [-]) as new arrays.

    young : E [Pa]; nu : ν [-]; sigma_y : yield stress [Pa].
    """
    _check_material(young, nu, sigma_y)
    eps = np.ascontiguousarray(np.asarray(eps, dtype=float).reshape(-1, 3, 3))
    eps_p_old = np.ascontiguousarray(np.asarray(eps_p_old, dtype=float).reshape(-1, 3, 3))
    if eps.shape != eps_p_old.shape:
        raise ModelInputError(f"eps {eps.shape} and eps_p_old {eps_p_old.shape} must have the same shape")
    mu = young / (2.0 * (1.0 + nu))
    lam = young * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))
    sig = np.empty_like(eps)
    eps_p = np.empty_like(eps)
    dep = np.empty(eps.shape[0])
    return_map_3d_many(eps, eps_p_old, lam, mu, float(sigma_y), sig, eps_p, dep)
    return sig, eps_p, dep


def radial_return_plane_stress(eps, eps_p_old, young: float, nu: float, sigma_y: float):
    """Plane-stress J2 return for (N, 3) Voigt strains (ε11, ε22, γ12).

    Returns (σ (N, 3) [Pa], ε_p (N, 3) [-], Δε̄_p (N,) [-], Δγ (N,) [1/Pa]). Raises ``RuntimeError`` if the
    scalar Newton failed at any point (not expected: the yield function is convex and monotone in Δγ).
    """
    _check_material(young, nu, sigma_y)
    eps = np.ascontiguousarray(np.asarray(eps, dtype=float).reshape(-1, 3))
    eps_p_old = np.ascontiguousarray(np.asarray(eps_p_old, dtype=float).reshape(-1, 3))
    if eps.shape != eps_p_old.shape:
        raise ModelInputError(f"eps {eps.shape} and eps_p_old {eps_p_old.shape} must have the same shape")
    sig = np.empty_like(eps)
    eps_p = np.empty_like(eps)
    dep = np.empty(eps.shape[0])
    dgam = np.empty(eps.shape[0])
    fails = return_map_plane_stress_many(eps, eps_p_old, float(young), float(nu), float(sigma_y), sig, eps_p, dep, dgam)
    if fails:
        raise RuntimeError(f"plane-stress return mapping did not converge at {fails} point(s)")
    return sig, eps_p, dep, dgam
