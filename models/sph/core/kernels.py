"""SPH smoothing kernels: Wendland C2 (default) and the Morris quintic spline, in 1, 2 and 3 dimensions.

Both kernels are written W(r, h) = σ_d / h^d · f(q), q = r/h, with

- Wendland C2 [Wendland1995]: f(q) = (1 − q/2)⁴ (1 + 2q) for q < 2 (support 2h);
  σ₁ = 3/4, σ₂ = 7/(4π), σ₃ = 21/(16π) (what DualSPHysics calls "quintic"; docs/theory/sph.md §1.1).
- Quintic spline [Morris1997]: f(q) = (3 − q)⁵ − 6(2 − q)⁵ + 15(1 − q)⁵, each term only while its bracket is
  positive (support 3h); σ₁ = 1/120, σ₂ = 7/(478π), σ₃ = 1/(120π).

The normalisations make ∫W dV = 1; tests/models/sph/test_kernels.py checks that and ∫(x − x₀) ⊗ ∇W dV = −I
by quadrature. Derivatives are dW/dr [1/m^(d+1)]; the gradient is ∇_a W_ab = dW/dr · (x_a − x_b)/r.

Kernels are identified in numba code by an integer ``kind`` (:data:`WENDLAND_C2`, :data:`QUINTIC`); the
Python classes carry the same number and the support radius.

References
----------
[Wendland1995] H. Wendland, Adv. Comput. Math. 4 (1995) 389–396.
[Morris1997] J. P. Morris, P. J. Fox, Y. Zhu, J. Comput. Phys. 136 (1997) 214–226.

>>> k = get_kernel("wendland_c2")
>>> k.support_factor, round(k.sigma(2), 6)
(2.0, 0.557042)
>>> float(k.w(0.0, 1.0, 3)) == 21 / (16 * 3.141592653589793)
True
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from ...common.errors import ModelInputError

WENDLAND_C2 = 0
QUINTIC = 1

_PI = math.pi


@njit(cache=True)
def kernel_sigma(kind, dim):
    """Dimensionless normalisation σ_d of kernel ``kind`` in ``dim`` dimensions (W = σ_d/h^d f(q)); 0 if unknown."""
    if kind == WENDLAND_C2:
        if dim == 1:
            return 0.75
        if dim == 2:
            return 7.0 / (4.0 * _PI)
        if dim == 3:
            return 21.0 / (16.0 * _PI)
    elif kind == QUINTIC:
        if dim == 1:
            return 1.0 / 120.0
        if dim == 2:
            return 7.0 / (478.0 * _PI)
        if dim == 3:
            return 1.0 / (120.0 * _PI)
    return 0.0


@njit(cache=True)
def kernel_support(kind):
    """Support radius in units of h: 2 for Wendland C2, 3 for the quintic spline."""
    if kind == QUINTIC:
        return 3.0
    return 2.0


@njit(cache=True)
def _shape(kind, q):
    """f(q) of the kernel (dimensionless)."""
    if kind == WENDLAND_C2:
        if q >= 2.0:
            return 0.0
        t = 1.0 - 0.5 * q
        return t * t * t * t * (1.0 + 2.0 * q)
    if q >= 3.0:
        return 0.0
    t3 = 3.0 - q
    s = t3 * t3 * t3 * t3 * t3
    if q < 2.0:
        t2 = 2.0 - q
        s -= 6.0 * t2 * t2 * t2 * t2 * t2
        if q < 1.0:
            t1 = 1.0 - q
            s += 15.0 * t1 * t1 * t1 * t1 * t1
    return s


@njit(cache=True)
def _dshape(kind, q):
    """df/dq of the kernel (dimensionless)."""
    if kind == WENDLAND_C2:
        if q >= 2.0:
            return 0.0
        t = 1.0 - 0.5 * q
        return -5.0 * q * t * t * t
    if q >= 3.0:
        return 0.0
    t3 = 3.0 - q
    s = t3 * t3 * t3 * t3
    if q < 2.0:
        t2 = 2.0 - q
        s -= 6.0 * t2 * t2 * t2 * t2
        if q < 1.0:
            t1 = 1.0 - q
            s += 15.0 * t1 * t1 * t1 * t1
    return -5.0 * s


@njit(cache=True)
def kernel_w(kind, r, h, dim):
    """W(r, h) [1/m^dim] for distance r [m], smoothing length h [m]."""
    return kernel_sigma(kind, dim) / h**dim * _shape(kind, r / h)


@njit(cache=True)
def kernel_dw(kind, r, h, dim):
    """dW/dr(r, h) [1/m^(dim+1)] for distance r [m], smoothing length h [m]."""
    return kernel_sigma(kind, dim) / h ** (dim + 1) * _dshape(kind, r / h)


@njit(cache=True, parallel=True)
def kernel_w_many(kind, r, h, dim, out):
    """Batch of :func:`kernel_w` over the array ``r`` [m] into ``out`` [1/m^dim]."""
    for i in prange(r.shape[0]):
        out[i] = kernel_w(kind, r[i], h, dim)


@njit(cache=True, parallel=True)
def kernel_dw_many(kind, r, h, dim, out):
    """Batch of :func:`kernel_dw` over the array ``r`` [m] into ``out`` [1/m^(dim+1)]."""
    for i in prange(r.shape[0]):
        out[i] = kernel_dw(kind, r[i], h, dim)


class Kernel:
    """A smoothing kernel: its numba id ``kind``, support radius factor, normalisation and vectorised W, dW/dr.

    Use :func:`get_kernel` or the instances :data:`WENDLAND` and :data:`QUINTIC_SPLINE`.
    """

    name: str = ""
    kind: int = -1

    @property
    def support_factor(self) -> float:
        """Support radius / h [-]."""
        return float(kernel_support(self.kind))

    def support(self, h: float) -> float:
        """Support radius [m] for smoothing length h [m]."""
        return self.support_factor * h

    def sigma(self, dim: int) -> float:
        """Normalisation σ_d [-] of W = σ_d/h^d f(r/h)."""
        _check_dim(dim)
        return float(kernel_sigma(self.kind, dim))

    def w(self, r, h: float, dim: int):
        """W(r, h) [1/m^dim]; r [m] scalar or array, h [m]."""
        return self._batch(kernel_w_many, r, h, dim)

    def dw(self, r, h: float, dim: int):
        """dW/dr(r, h) [1/m^(dim+1)]; r [m] scalar or array, h [m]."""
        return self._batch(kernel_dw_many, r, h, dim)

    def _batch(self, fn, r, h, dim):
        _check_dim(dim)
        if not (h > 0 and np.isfinite(h)):
            raise ModelInputError(f"smoothing length h must be a positive length in metres, got {h!r}")
        arr = np.ascontiguousarray(np.atleast_1d(np.asarray(r, dtype=float)).ravel())
        out = np.empty_like(arr)
        fn(self.kind, arr, float(h), int(dim), out)
        if np.ndim(r) == 0:
            return float(out[0])
        return out.reshape(np.shape(r))

    def __repr__(self) -> str:
        return f"<kernel {self.name}>"


class WendlandC2(Kernel):
    """Wendland C2, f(q) = (1 − q/2)⁴(1 + 2q), support 2h [Wendland1995]. The default."""

    name = "wendland_c2"
    kind = WENDLAND_C2


class QuinticSpline(Kernel):
    """Morris quintic spline, support 3h [Morris1997]."""

    name = "quintic"
    kind = QUINTIC


WENDLAND = WendlandC2()
QUINTIC_SPLINE = QuinticSpline()
_BY_NAME = {"wendland_c2": WENDLAND, "wendland": WENDLAND, "quintic": QUINTIC_SPLINE, "quintic_spline": QUINTIC_SPLINE}


def get_kernel(name: str | Kernel) -> Kernel:
    """The kernel called ``name`` ("wendland_c2" (default), "quintic"), or the kernel itself."""
    if isinstance(name, Kernel):
        return name
    try:
        return _BY_NAME[str(name).lower()]
    except KeyError:
        raise ModelInputError(f"kernel = {name!r}: expected one of {sorted(_BY_NAME)}") from None


def _check_dim(dim):
    if dim not in (1, 2, 3):
        raise ModelInputError(f"dim = {dim!r}: expected 1, 2 or 3")
