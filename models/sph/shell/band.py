"""Banded Cholesky of the shell's tangent on two cores: one separator, two halves factorised at once.

The particles are numbered along the tape, so the scaled tangent A = S K S is a band of half-width kd
(≈ (2 ny + 2)·6: 209 at 250 µm, 497 at 100 µm). LAPACK's band Cholesky (dpbtrf) costs ≈ n·kd² flops and runs on
one core whatever the BLAS threads (measured: bit-identical factors and the same time on 1 and 2 threads,
BENCHMARKS.md "Tape shell"). A separator of kd consecutive unknowns in the middle cuts the band into two
uncoupled halves (no entry of A joins unknowns more than kd apart). Ordered as

    P A Pᵀ = [[A₁, 0, B₁], [0, A₂, B₂], [B₁ᵀ, B₂ᵀ, C]],   L = [[L₁, 0, 0], [0, L₂, 0], [W₁ᵀ, W₂ᵀ, L_s]],

with A₁ the first half, A₂ the second half *in reverse order* and C the separator, B₁ and B₂ are non-zero only in
the last kd rows of their half. Then W = L⁻¹ B (forward substitution) is non-zero only in those rows too and needs
only the last kd × kd block of the half's factor, and the Schur complement C − W₁ᵀW₁ − W₂ᵀW₂ is a dense kd × kd
matrix: the two band factorisations (≈ n·kd²/2 flops each) run on two threads, the separator costs O(kd³)
[George1973; the two-way dissection of a band, cf. Golub & Van Loan, Matrix Computations, 4th ed., §4.5].
LAPACK is called through scipy's ``cython_lapack`` function pointers with ctypes, which releases the GIL (scipy's
Python wrappers of dpbtrf hold it: two of them on two threads took as long as one after the other).

The factor differs from dpbtrf's of the whole band only by the order of the eliminations (round-off), and does
not depend on the number of threads used (the same operations in the same order, a test).

References
----------
[George1973] A. George, "Nested dissection of a regular finite element mesh", SIAM J. Numer. Anal. 10 (1973).
"""

from __future__ import annotations

import ctypes
import os

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
from numba import njit

_INT = ctypes.POINTER(ctypes.c_int)
_PTR = ctypes.c_void_p
_LAPACK = {}


def _lapack(name):
    """A GIL-releasing ctypes handle to scipy's LAPACK routine ``name`` (dpbtrf or dtbtrs)."""
    if name not in _LAPACK:
        from numba.extending import get_cython_function_address

        addr = get_cython_function_address("scipy.linalg.cython_lapack", name)
        if name == "dpbtrf":  # (uplo, n, kd, ab, ldab, info)
            proto = ctypes.CFUNCTYPE(None, ctypes.c_char_p, _INT, _INT, _PTR, _INT, _INT)
        elif name == "dtbtrs":  # (uplo, trans, diag, n, kd, nrhs, ab, ldab, b, ldb, info)
            proto = ctypes.CFUNCTYPE(
                None, ctypes.c_char_p, ctypes.c_char_p, ctypes.c_char_p, _INT, _INT, _INT, _PTR, _INT, _PTR, _INT, _INT
            )
        else:
            raise ValueError(f"no ctypes prototype for LAPACK routine {name!r}")
        _LAPACK[name] = proto(addr)
    return _LAPACK[name]


def _c_int(value):
    return ctypes.byref(ctypes.c_int(int(value)))


def band_cholesky(ab):
    """Cholesky factor in place of the SPD band ``ab`` (LAPACK lower storage, Fortran order); returns dpbtrf's info."""
    if not (ab.flags.f_contiguous and ab.dtype == np.float64):
        raise ValueError("band storage must be a Fortran-ordered float64 array")
    info = ctypes.c_int(0)
    kd = ab.shape[0] - 1
    n = ab.shape[1]
    _lapack("dpbtrf")(b"L", _c_int(n), _c_int(kd), ab.ctypes.data_as(_PTR), _c_int(kd + 1), ctypes.byref(info))
    return info.value


def band_triangular_solve(ab, b, transpose):
    """b ← L⁻¹ b (``transpose`` False) or L⁻ᵀ b (True) in place, L the lower band factor ``ab``; returns info.

    ``b``: Fortran-ordered float64 (n, nrhs).
    """
    if not (b.flags.f_contiguous and b.dtype == np.float64 and b.ndim == 2 and b.shape[0] == ab.shape[1]):
        raise ValueError("right-hand sides must be a Fortran-ordered float64 (n, nrhs) array matching the factor")
    info = ctypes.c_int(0)
    kd = ab.shape[0] - 1
    _lapack("dtbtrs")(
        b"L", b"T" if transpose else b"N", b"N", _c_int(ab.shape[1]), _c_int(kd), _c_int(b.shape[1]),
        ab.ctypes.data_as(_PTR), _c_int(kd + 1), b.ctypes.data_as(_PTR), _c_int(b.shape[0]), ctypes.byref(info),
    )  # fmt: skip
    return info.value


_WORKER = []  # one helper thread, started on first use (a thread per call cost ~0.1 ms: a 250 µm solve is 2 ms)
if hasattr(os, "register_at_fork"):  # POSIX: a forked child has no helper thread, so it starts its own
    os.register_at_fork(after_in_child=_WORKER.clear)
_PARALLEL_SOLVE_MIN = 500_000  # m·kd of a half below which its triangular solves run on the calling thread


def _both(fn, first, second, threads):
    """fn(*first) and fn(*second), the second on a helper thread where ``threads`` ≥ 2; returns both results
    (an exception on the helper is raised on the calling thread)."""
    if threads < 2:
        return fn(*first), fn(*second)
    if not _WORKER:
        from concurrent.futures import ThreadPoolExecutor

        _WORKER.append(ThreadPoolExecutor(max_workers=1, thread_name_prefix="rebcosim-band"))
    future = _WORKER[0].submit(fn, *second)
    try:
        a = fn(*first)
    finally:
        b = future.result()
    return a, b


@njit(cache=True)
def _split_add(gi, gj, v, m, s, ab1, ab2, c, b1, b2):
    """Add v = A[gi, gj] (gi ≥ gj, gi − gj ≤ kd) to the split storage (see :class:`SplitBandCholesky`)."""
    kd = ab1.shape[0] - 1
    off = m + s
    if gi < m:  # both in the first half
        ab1[gi - gj, gj] += v
    elif gj >= off:  # both in the second half, reversed: local l = n2 − 1 − (g − off), li ≤ lj
        n2 = ab2.shape[1]
        li = n2 - 1 - (gi - off)
        lj = n2 - 1 - (gj - off)
        ab2[lj - li, li] += v
    elif gi < off:
        if gj >= m:  # both in the separator (lower triangle)
            c[gi - m, gj - m] += v
        else:  # separator row, first-half column: B₁[row in the last kd of A₁, separator column]
            b1[gj - (m - kd), gi - m] += v
    else:  # second-half row, separator column (gj ≥ m: gi − gj ≤ kd)
        n2 = ab2.shape[1]
        li = n2 - 1 - (gi - off)
        b2[li - (n2 - kd), gj - m] += v


@njit(cache=True, nogil=True)
def _zero(a):
    """a[...] = 0 for a 2-D array in its memory order (numba's ``a[:, :] = 0`` walks a Fortran array across its
    rows: 7× slower on the 250 µm band)."""
    if a.strides[0] <= a.strides[1]:
        for j in range(a.shape[1]):
            for i in range(a.shape[0]):
                a[i, j] = 0.0
    else:
        for i in range(a.shape[0]):
            for j in range(a.shape[1]):
                a[i, j] = 0.0


@njit(cache=True, nogil=True)
def _find_block(indptr, indices, row, col):
    """Position of block (row, col) in a BSR matrix with sorted indices, or −1 where it is not stored."""
    lo, hi = indptr[row], indptr[row + 1]
    end = hi
    while lo < hi:
        mid = (lo + hi) // 2
        if indices[mid] < col:
            lo = mid + 1
        else:
            hi = mid
    return lo if lo < end and indices[lo] == col else -1


@njit(cache=True, nogil=True)
def _split_from_bsr(part, indptr, indices, data, scale, m, s, ab1, ab2, c, b1, b2):
    """Scaled lower band of a BSR matrix (b × b blocks, sorted indices; m and s multiples of b) into the split
    storage.

    ``part`` 0: the first half, ``ab1``, and its coupling to the separator, ``b1``; 1: the reversed second half,
    ``ab2``, and ``b2``; 2: the separator's own block ``c``. Each part zeroes and writes only its own arrays, so
    parts 0 and 1 run on two threads (nogil). The storage is written one block column of it at a time, zeroed and
    filled while in cache (the band is 240 MB at 100 µm, 85 % of it fill-in zeros): the first half column gj from
    the blocks (br, gj's block) of the rows below it, found by bisection; the reversed second half's column li
    holds row gi of A, i.e. the lower blocks of one block row.
    """
    bs = data.shape[1]
    kd = ab1.shape[0] - 1
    off = m + s
    n2 = ab2.shape[1]
    nb = indptr.size - 1
    reach = kd // bs + 1  # block rows below a block column that the band reaches
    if part == 0:
        _zero(b1)
        for bc in range(m // bs):
            c0 = bc * bs
            for j in range(bs):
                for r in range(kd + 1):
                    ab1[r, c0 + j] = 0.0
            for br in range(bc, min(bc + reach + 1, off // bs)):
                q = _find_block(indptr, indices, br, bc)
                if q < 0:
                    continue
                r0 = br * bs
                for j in range(bs):
                    gj = c0 + j
                    sj = scale[gj]
                    for i in range(bs):
                        gi = r0 + i
                        if gj <= gi and gi - gj <= kd:
                            if gi < m:
                                ab1[gi - gj, gj] += scale[gi] * data[q, i, j] * sj
                            else:  # separator row: B₁[row in the last kd of A₁, separator column]
                                b1[gj - (m - kd), gi - m] += scale[gi] * data[q, i, j] * sj
    elif part == 1:
        _zero(b2)
        for brow in range(off // bs, nb):
            r0 = brow * bs
            for i in range(bs):
                li = n2 - 1 - (r0 + i - off)
                for r in range(kd + 1):
                    ab2[r, li] = 0.0
            for p in range(indptr[brow], indptr[brow + 1]):
                bcol = indices[p]
                c0 = bcol * bs
                if bcol > brow or c0 < m:
                    continue
                for i in range(bs):
                    gi = r0 + i
                    si = scale[gi]
                    li = n2 - 1 - (gi - off)
                    for j in range(bs):
                        gj = c0 + j
                        if gj <= gi and gi - gj <= kd:
                            if gj >= off:  # column li of ab2 holds row gi of A (reversed)
                                ab2[gi - gj, li] += si * data[p, i, j] * scale[gj]
                            else:  # separator column: B₂[row in the last kd of the reversed A₂, column]
                                b2[li - (n2 - kd), gj - m] += si * data[p, i, j] * scale[gj]
    else:
        _zero(c)
        for brow in range(m // bs, off // bs):
            r0 = brow * bs
            for p in range(indptr[brow], indptr[brow + 1]):
                bcol = indices[p]
                c0 = bcol * bs
                if bcol > brow or c0 < m:
                    continue
                for j in range(bs):
                    gj = c0 + j
                    for i in range(bs):
                        gi = r0 + i
                        if gj <= gi:
                            c[gi - m, gj - m] += scale[gi] * data[p, i, j] * scale[gj]


@njit(cache=True, nogil=True)
def _split_from_csr(part, indptr, indices, data, scale, m, s, ab1, ab2, c, b1, b2):
    """As :func:`_split_from_bsr` for a CSR matrix."""
    kd = ab1.shape[0] - 1
    off = m + s
    if part == 0:
        _zero(ab1)
        _zero(b1)
        lo, hi = 0, off
    elif part == 1:
        _zero(ab2)
        _zero(b2)
        lo, hi = off, indptr.size - 1
    else:
        _zero(c)
        lo, hi = m, off
    for i in range(lo, hi):
        for p in range(indptr[i], indptr[i + 1]):
            j = indices[p]
            if j > i or i - j > kd or (part == 0 and j >= m) or (part != 0 and j < m):
                continue
            _split_add(i, j, scale[i] * data[p] * scale[j], m, s, ab1, ab2, c, b1, b2)


@njit(cache=True)
def _tail_block(ab, kd):
    """The last kd × kd block of the lower band factor ``ab`` as a dense lower-triangular matrix."""
    n = ab.shape[1]
    out = np.zeros((kd, kd))
    for j in range(kd):
        for i in range(j, kd):
            out[i, j] = ab[i - j, n - kd + j]
    return out


def bandwidth(k):
    """Lower bandwidth of a sparse matrix (BSR: from its block pattern)."""
    if sp.isspmatrix_bsr(k) or isinstance(k, sp.bsr_array):
        bs = k.blocksize[0]
        rows = np.repeat(np.arange(k.indptr.size - 1), np.diff(k.indptr))
        return int(bs * np.max(np.abs(rows - k.indices)) + bs - 1) if rows.size else 0
    k = k.tocsr()
    rows = np.repeat(np.arange(k.indptr.size - 1), np.diff(k.indptr))
    return int(np.max(np.abs(rows - k.indices))) if rows.size else 0


def _storage(workspace, key, shape):
    """A Fortran-ordered array of ``shape`` (contents undefined), reused from ``workspace[key]`` where it fits."""
    arr = None if workspace is None else workspace.get(key)
    if arr is not None and arr.shape == shape:
        return arr
    arr = np.empty(shape, order="F")
    if workspace is not None:
        workspace[key] = arr
    return arr


class SplitBandCholesky:
    """Cholesky factor of the symmetrically scaled tangent S K S, S = diag(|K_ii|^-½), by two-way dissection.

    ``k``: the tangent (scipy sparse, symmetric positive definite after scaling: the scaling brings the position
    and director rows, 1e7 N/m against 1e-6 N·m, to one level). ``threads``: 2 factorises (and, for halves of
    m·kd ≥ 5e5, solves) the halves at once; 1 one after the other, with the same numbers. A band too short to
    split (n < 5 kd), or ``dissect`` False (the baseline of benchmarks/bench_shell.py), is factorised whole by
    dpbtrf. ``workspace``: a dict whose band storage the next factorisation reuses and overwrites (for a caller
    that keeps one factorisation alive at a time: 240 MB at 100 µm, whose fresh allocation costs page faults).
    Raises numpy.linalg.LinAlgError where S K S is not positive definite (a buckling or softening state).
    """

    def __init__(self, k, workspace=None, threads=2, dissect=True):
        diag = np.abs(k.diagonal())
        diag[diag == 0] = 1.0
        self.scale = 1.0 / np.sqrt(diag)
        self.shape = k.shape
        self.threads = int(threads)
        n = k.shape[0]
        kd = bandwidth(k)
        self.kd = kd
        bsr = sp.isspmatrix_bsr(k) or isinstance(k, sp.bsr_array)
        bs = k.blocksize[0] if bsr else 1
        split = dissect and kd > 0 and n >= 5 * kd
        s = -(-kd // bs) * bs if split else 0  # the separator: ≥ kd unknowns, whole blocks
        m = (n - s) // 2 // bs * bs if split else n
        self.m, self.s = m, s
        ab1 = _storage(workspace, "band1", (kd + 1, m))
        ab2 = _storage(workspace, "band2", (kd + 1, n - m - s))
        c = np.empty((s, s))
        b1 = np.empty((kd if split else 0, s))
        b2 = np.empty_like(b1)
        if bsr:
            if not k.has_sorted_indices:
                k = k.sorted_indices()
            fill, args = _split_from_bsr, (k.indptr, k.indices, np.ascontiguousarray(k.data))
        else:
            k = k.tocsr()
            fill, args = _split_from_csr, (k.indptr, k.indices, k.data)
        args = args + (self.scale, m, s, ab1, ab2, c, b1, b2)

        def half(part, ab, b):
            """Fill, factorise and (split) W = L_tail⁻¹ B of one half; returns (dpbtrf info, W)."""
            fill(part, *args)
            info = band_cholesky(ab)
            if info != 0 or not split:
                return info, None
            return 0, sla.solve_triangular(_tail_block(ab, kd), b, lower=True, check_finite=False)

        if not split:
            info, _ = half(0, ab1, b1)
            self.bands = (ab1,)
            if info != 0:
                raise np.linalg.LinAlgError(f"tangent not positive definite (dpbtrf info = {info})")
            return
        (info1, self.w1), (info2, self.w2) = _both(half, (0, ab1, b1), (1, ab2, b2), self.threads)
        if info1 != 0 or info2 != 0:
            raise np.linalg.LinAlgError(f"tangent not positive definite (dpbtrf info = {info1}, {info2})")
        fill(2, *args)
        self.bands = (ab1, ab2)
        schur = np.tril(c) + np.tril(c, -1).T - self.w1.T @ self.w1 - self.w2.T @ self.w2
        try:
            self.ls = np.linalg.cholesky(schur)
        except np.linalg.LinAlgError:
            raise np.linalg.LinAlgError("tangent not positive definite (separator's Schur complement)") from None

    def solve(self, rhs):
        """K⁻¹ rhs for rhs of shape (n,) or (n, nrhs)."""
        b = self.scale * rhs if rhs.ndim == 1 else self.scale[:, None] * rhs
        b2d = b.reshape(b.shape[0], -1)
        if len(self.bands) == 1:
            x = np.asfortranarray(b2d)
            for transpose in (False, True):
                info = band_triangular_solve(self.bands[0], x, transpose)
                if info != 0:
                    raise np.linalg.LinAlgError(f"dtbtrs info = {info}")
        else:
            m, s, kd = self.m, self.s, self.kd
            x1 = np.asfortranarray(b2d[:m])
            x2 = np.asfortranarray(b2d[m + s :][::-1])
            threads = self.threads if m * kd >= _PARALLEL_SOLVE_MIN else 1
            infos = _both(band_triangular_solve, (self.bands[0], x1, False), (self.bands[1], x2, False), threads)
            rs = b2d[m : m + s] - self.w1.T @ x1[-kd:] - self.w2.T @ x2[-kd:]
            xs = sla.solve_triangular(self.ls, rs, lower=True, check_finite=False)
            xs = sla.solve_triangular(self.ls, xs, lower=True, trans="T", check_finite=False)
            x1[-kd:] -= self.w1 @ xs
            x2[-kd:] -= self.w2 @ xs
            infos += _both(band_triangular_solve, (self.bands[0], x1, True), (self.bands[1], x2, True), threads)
            if any(infos):
                raise np.linalg.LinAlgError(f"dtbtrs info = {infos}")
            x = np.concatenate((x1, xs, x2[::-1]))
        x = x.reshape(b.shape)
        return self.scale * x if rhs.ndim == 1 else self.scale[:, None] * x
