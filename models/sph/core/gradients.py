"""Kernel values, kernel gradients and the Bonet–Lok gradient correction on a fixed neighbour list: the corrected
gradients of every SPH discretisation here (the solid, the Gray scheme, the shell).

For each stored pair (a, b): W_ab = W(|X_a − X_b|, h) and ∇_a W_ab = dW/dr · (X_a − X_b)/r, in the
reference configuration (TLSPH and the shell compute them once; :func:`pair_kernel`). The correction
[BonetLok1999; RandlesLibersky1996]

    L_a = [ Σ_b V_b ∇_a W_ab ⊗ (X_b − X_a) ]⁻¹,   ∇̃W_ab = L_a ∇_a W_ab,

makes Σ_b V_b (φ_b − φ_a) ∇̃W_ab exact for every linear field φ, including at free surfaces
(docs/theory/sph.md §1.3). Two forms of it:

- :func:`correction_matrices`: the (N, 3, 3) matrices L_a, for kernels that apply them per pair (the solid). Every
  vector has 3 components; in 2-D (1-D) the unused rows and columns of L are the identity, so the same 3-D kernels
  serve all dimensions. numba, closed-form 3 × 3 inverse.
- :func:`corrected_gradients`: the (nnz, d) weights V_b ∇̃W_ab of every pair, for a discretisation that stores them
  (the shell's c_ab). numpy, with L_a = M_a⁻ᵀ, M_a = Σ_b V_b (X_b − X_a) ⊗ ∇_a W_ab inverted by LAPACK.

The two give the same L_a up to the last bits (the products of the moment sums are formed in another order and the
inverses differ by a few ulps), which is why each discretisation keeps its own: the solid's and the shell's results
are pinned bit for bit by tests/reference_outputs.py. Both refuse a neighbourhood that cannot correct the gradient
(det M_a ≤ 1e-8 in magnitude) with the same error.

References
----------
[BonetLok1999] J. Bonet, T.-S. L. Lok, CMAME 180 (1999) 97–115.
[RandlesLibersky1996] P. W. Randles, L. D. Libersky, CMAME 139 (1996) 375–408.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ...common.errors import ModelInputError
from .kernels import get_kernel, kernel_dw, kernel_w
from .neighbours import Neighbours


@njit(cache=True)
def inv3(m, out):
    """Closed-form inverse of the 3×3 matrix ``m`` into ``out``; returns det(m) (out undefined if 0)."""
    c00 = m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1]
    c01 = m[1, 2] * m[2, 0] - m[1, 0] * m[2, 2]
    c02 = m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0]
    det = m[0, 0] * c00 + m[0, 1] * c01 + m[0, 2] * c02
    if det == 0.0:
        return 0.0
    r = 1.0 / det
    out[0, 0] = c00 * r
    out[1, 0] = c01 * r
    out[2, 0] = c02 * r
    out[0, 1] = (m[0, 2] * m[2, 1] - m[0, 1] * m[2, 2]) * r
    out[1, 1] = (m[0, 0] * m[2, 2] - m[0, 2] * m[2, 0]) * r
    out[2, 1] = (m[0, 1] * m[2, 0] - m[0, 0] * m[2, 1]) * r
    out[0, 2] = (m[0, 1] * m[1, 2] - m[0, 2] * m[1, 1]) * r
    out[1, 2] = (m[0, 2] * m[1, 0] - m[0, 0] * m[1, 2]) * r
    out[2, 2] = (m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]) * r
    return det


@njit(cache=True, parallel=True)
def _pair_kernel(x3, nbr_ptr, nbr_idx, kind, h, dim, w_out, gradw_out):
    """W_ab [1/m^d] and ∇_a W_ab [1/m^(d+1)] (3 components) for every stored pair."""
    n = x3.shape[0]
    for a in prange(n):
        for p in range(nbr_ptr[a], nbr_ptr[a + 1]):
            b = nbr_idx[p]
            d0 = x3[a, 0] - x3[b, 0]
            d1 = x3[a, 1] - x3[b, 1]
            d2 = x3[a, 2] - x3[b, 2]
            r = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            w_out[p] = kernel_w(kind, r, h, dim)
            g = kernel_dw(kind, r, h, dim) / r if r > 0.0 else 0.0
            gradw_out[p, 0] = g * d0
            gradw_out[p, 1] = g * d1
            gradw_out[p, 2] = g * d2


@njit(cache=True, parallel=True)
def _correction(x3, vol, nbr_ptr, nbr_idx, gradw, dim, l_out, det_out):
    """L_a = [Σ_b V_b ∇_aW_ab ⊗ (X_b − X_a)]⁻¹ with identity in unused dimensions; det of the moment matrix."""
    n = x3.shape[0]
    for a in prange(n):
        m = np.zeros((3, 3))
        for p in range(nbr_ptr[a], nbr_ptr[a + 1]):
            b = nbr_idx[p]
            for i in range(dim):
                for j in range(dim):
                    m[i, j] += vol[b] * gradw[p, i] * (x3[b, j] - x3[a, j])
        for i in range(dim, 3):
            m[i, i] = 1.0
        det_out[a] = inv3(m, l_out[a])


def as3(x) -> np.ndarray:
    """(N, 3) copy of (N, d) positions or vectors, padded with zeros."""
    x = np.asarray(x, dtype=float)
    out = np.zeros((x.shape[0], 3))
    out[:, : x.shape[1]] = x
    return out


def pair_kernel(x_ref, nbrs: Neighbours, h: float, kernel="wendland_c2", dim: int | None = None):
    """Kernel values (nnz,) [1/m^d] and gradients ∇_a W_ab (nnz, 3) [1/m^(d+1)] on the pairs of ``nbrs``.

    x_ref : (N, d) reference positions [m]; h : smoothing length [m]; dim defaults to d.
    """
    x_ref = np.asarray(x_ref, dtype=float)
    dim = x_ref.shape[1] if dim is None else dim
    k = get_kernel(kernel)
    k.sigma(dim)  # validates dim
    w = np.empty(nbrs.n_pairs)
    gw = np.empty((nbrs.n_pairs, 3))
    _pair_kernel(as3(x_ref), nbrs.nbr_ptr, nbrs.nbr_idx, k.kind, float(h), int(dim), w, gw)
    return w, gw


def correction_matrices(x_ref, vol, nbrs: Neighbours, gradw, dim: int | None = None) -> np.ndarray:
    """(N, 3, 3) Bonet–Lok matrices L_a.

    x_ref : (N, d) reference positions [m]; vol : (N,) particle volumes (areas in 2-D) [m^d];
    gradw : (nnz, 3) from :func:`pair_kernel`. Raises ``ModelInputError`` naming the first particle whose
    neighbourhood cannot correct the gradient (too few or collinear neighbours).
    """
    x_ref = np.asarray(x_ref, dtype=float)
    dim = x_ref.shape[1] if dim is None else dim
    n = x_ref.shape[0]
    lmat = np.zeros((n, 3, 3))
    det = np.empty(n)
    _correction(as3(x_ref), np.asarray(vol, dtype=float), nbrs.nbr_ptr, nbrs.nbr_idx, gradw, int(dim), lmat, det)
    _refuse_singular(det, x_ref, nbrs)
    return lmat


def corrected_gradients(x_ref, vol, nbrs: Neighbours, gradw) -> np.ndarray:
    """(nnz, d) corrected kernel gradients times the neighbour's volume, V_b L_a ∇_a W_ab, on the pairs of ``nbrs``.

    With these weights Σ_b (φ_b − φ_a) V_b L_a ∇_a W_ab is the exact gradient of every linear φ. x_ref : (N, d)
    reference positions [m]; vol : (N,) particle volumes (areas in 2-D) [m^d]; gradw : (nnz, 3) from
    :func:`pair_kernel` (its first d components are used). L_a = M_a⁻ᵀ, M_a = Σ_b V_b (X_b − X_a) ⊗ ∇_a W_ab
    (module docstring). Raises ``ModelInputError`` as :func:`correction_matrices` does.

    >>> from rebcosim.models.sph.core.neighbours import find_neighbours
    >>> x = np.stack(np.meshgrid(np.arange(5.0), np.arange(5.0), indexing="ij"), -1).reshape(-1, 2)
    >>> nbrs = find_neighbours(x, 2.6)
    >>> c = corrected_gradients(x, np.ones(25), nbrs, pair_kernel(x, nbrs, 1.3)[1])
    >>> phi = x @ np.array([2.0, -3.0])  # a linear field: its gradient (2, −3) everywhere, edges included
    >>> a = nbrs.owners()
    >>> grad = np.zeros((25, 2))
    >>> np.add.at(grad, a, (phi[nbrs.nbr_idx] - phi[a])[:, None] * c)
    >>> bool(np.allclose(grad, [2.0, -3.0], rtol=0, atol=1e-12))
    True
    """
    x_ref = np.asarray(x_ref, dtype=float)
    n, dim = x_ref.shape
    owner = nbrs.owners()
    xba = x_ref[nbrs.nbr_idx] - x_ref[owner]
    grad = np.ascontiguousarray(np.asarray(gradw, dtype=float)[:, :dim])
    vb = np.asarray(vol, dtype=float)[nbrs.nbr_idx][:, None]
    mom = np.zeros((n, dim, dim))
    np.add.at(mom, owner, vb[:, :, None] * xba[:, :, None] * grad[:, None, :])
    _refuse_singular(np.linalg.det(mom), x_ref, nbrs)
    minv_t = np.transpose(np.linalg.inv(mom), (0, 2, 1))
    return vb * np.einsum("pij,pj->pi", minv_t[owner], grad)


def _refuse_singular(det, x_ref, nbrs: Neighbours) -> None:
    """``ModelInputError`` naming the first particle whose moment matrix has |det| ≤ 1e-8 (or is not finite)."""
    bad = np.flatnonzero(~(np.abs(det) > 1e-8))
    if bad.size:
        a = int(bad[0])
        raise ModelInputError(
            f"{bad.size} particle(s) have a singular gradient-correction matrix (first: particle {a} at "
            f"{x_ref[a].tolist()} m with {int(nbrs.counts()[a])} neighbours); increase h or fill the gap"
        )
