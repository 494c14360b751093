"""Closed-form partial inductances of flat (zero-thickness) rectangular bars.

The partial (mutual) inductance of two parallel, coplanar bars that carry uniform sheet currents along the same
direction is [Ruehli1972]

.. math::

    M_{ij} = \\frac{\\mu_0}{4\\pi w_i w_j} \\int_{A_i}\\int_{A_j} \\frac{dA\\, dA'}{|r - r'|},

and the four-fold integral over rectangles :math:`[x_1,x_2]\\times[y_1,y_2]` and :math:`[x_3,x_4]\\times[y_3,y_4]` is
:math:`\\sum_{p,q} s_p s_q F(X_p, Y_q)` with :math:`X \\in \\{x_4-x_1, x_4-x_2, x_3-x_1, x_3-x_2\\}`, signs
:math:`s = (+,-,-,+)`, likewise for Y, and the antiderivative (even in both arguments)

.. math::

    F(x, y) = \\tfrac12 x^2 y\\,\\mathrm{asinh}(y/x) + \\tfrac12 x y^2\\,\\mathrm{asinh}(x/y) - (x^2+y^2)^{3/2}/6

(docs/theory/peec.md §2). The sum cancels like (R/h)⁴ for distant bars, so beyond ``far`` bar sizes the integral
is taken with a 2×2 Gauss rule on each rectangle (error ~ (h/R)⁴, below the closed form's rounding there).

References
----------
[Ruehli1972] A. E. Ruehli, "Inductance calculations in a complex integrated circuit environment",
IBM J. Res. Dev. 16, 470 (1972).

>>> round(rect_pair_integral(0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0), 7)  # unit square, 4 ln(1+√2) − (4/3)(√2−1)
2.9732096
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..common.materials import MU0

FAR_FIELD_RATIO = 30.0  # centre distance / largest bar size beyond which Gauss 2×2 replaces the closed form


@njit(cache=True)
def _antiderivative(x: float, y: float) -> float:
    """F(|x|, |y|) of the module docstring [m⁴]; the limits F(0, y) = −|y|³/6, F(x, 0) = −|x|³/6 are taken."""
    x = abs(x)
    y = abs(y)
    r = np.sqrt(x * x + y * y)
    value = -r * r * r / 6.0
    if x > 0.0 and y > 0.0:
        value += 0.5 * x * x * y * np.arcsinh(y / x) + 0.5 * x * y * y * np.arcsinh(x / y)
    return value


@njit(cache=True)
def _rect_pair_integral(x1, x2, y1, y2, x3, x4, y3, y4) -> float:
    """∫∫ dA dA'/|r − r'| over two coplanar rectangles [m³], closed form (module docstring)."""
    total = 0.0
    xs = (x4 - x1, x4 - x2, x3 - x1, x3 - x2)
    ys = (y4 - y1, y4 - y2, y3 - y1, y3 - y2)
    signs = (1.0, -1.0, -1.0, 1.0)
    for p in range(4):
        for q in range(4):
            total += signs[p] * signs[q] * _antiderivative(xs[p], ys[q])
    return total


@njit(cache=True)
def _rect_pair_gauss(x1, x2, y1, y2, x3, x4, y3, y4) -> float:
    """The same integral by a 2×2 Gauss rule on each rectangle [m³]; for well-separated rectangles only."""
    g = 0.5 / np.sqrt(3.0)
    area = (x2 - x1) * (y2 - y1) * (x4 - x3) * (y4 - y3)
    total = 0.0
    for a in (-g, g):
        xa = 0.5 * (x1 + x2) + a * (x2 - x1)
        for b in (-g, g):
            ya = 0.5 * (y1 + y2) + b * (y2 - y1)
            for c in (-g, g):
                xc = 0.5 * (x3 + x4) + c * (x4 - x3)
                for d in (-g, g):
                    yc = 0.5 * (y3 + y4) + d * (y4 - y3)
                    total += 1.0 / np.sqrt((xa - xc) ** 2 + (ya - yc) ** 2)
    return total * area / 16.0


@njit(cache=True)
def _pair_integral(ra, rb, far: float) -> float:
    """Closed form near, Gauss far; coordinates are shifted to ``ra``'s corner to limit cancellation."""
    ox = ra[0]
    oy = ra[2]
    size = max(ra[1] - ra[0], ra[3] - ra[2], rb[1] - rb[0], rb[3] - rb[2])
    dx = 0.5 * (rb[0] + rb[1] - ra[0] - ra[1])
    dy = 0.5 * (rb[2] + rb[3] - ra[2] - ra[3])
    if dx * dx + dy * dy > (far * size) ** 2:
        return _rect_pair_gauss(
            ra[0] - ox, ra[1] - ox, ra[2] - oy, ra[3] - oy, rb[0] - ox, rb[1] - ox, rb[2] - oy, rb[3] - oy
        )
    return _rect_pair_integral(
        ra[0] - ox, ra[1] - ox, ra[2] - oy, ra[3] - oy, rb[0] - ox, rb[1] - ox, rb[2] - oy, rb[3] - oy
    )


@njit(cache=True)
def _fill_partial_inductance(rects_a, rects_b, symmetric, far, out):
    """out[i, j] = ∫∫/(w_i w_j) for bars with current along x; widths are the y-extents [m]. Returns 0."""
    na = rects_a.shape[0]
    nb = rects_b.shape[0]
    for i in range(na):
        wi = rects_a[i, 3] - rects_a[i, 2]
        j0 = i if symmetric else 0
        for j in range(j0, nb):
            wj = rects_b[j, 3] - rects_b[j, 2]
            value = _pair_integral(rects_a[i], rects_b[j], far) / (wi * wj)
            out[i, j] = value
            if symmetric:
                out[j, i] = value
    return 0


def rect_pair_integral(x1, x2, y1, y2, x3, x4, y3, y4) -> float:
    """∫∫ dA dA'/|r − r'| [m³] over rectangles [x1,x2]×[y1,y2] and [x3,x4]×[y3,y4] in one plane (closed form)."""
    return float(_rect_pair_integral(*(float(v) for v in (x1, x2, y1, y2, x3, x4, y3, y4))))


def partial_inductance(
    bars_a: np.ndarray, bars_b: np.ndarray | None = None, far: float = FAR_FIELD_RATIO
) -> np.ndarray:
    """Partial inductance matrix of flat bars whose currents run along x [H].

    Parameters
    ----------
    bars_a : (na, 4) float — rectangles (x1, x2, y1, y2) [m]; current along x, width = y2 − y1
    bars_b : (nb, 4) float or None — second set [m]; None means ``bars_a`` (symmetric matrix, half the work)
    far : float — centre distance in bar sizes beyond which the 2×2 Gauss rule is used [-]

    Returns
    -------
    (na, nb) float — M_ij = μ0/(4π w_i w_j) ∫∫ dA dA'/|r − r'| [H] [Ruehli1972]. Bars along y are handled by
    swapping their x and y coordinates before the call.

    >>> m = partial_inductance(np.array([[0.0, 1e-3, 0.0, 1e-4]]))
    >>> f"{m[0, 0]:.4e}"  # docs/theory/peec.md §5, T1: flat bar 1 mm × 0.1 mm
    '7.0573e-10'
    """
    a = np.ascontiguousarray(bars_a, dtype=float)
    if a.ndim != 2 or a.shape[1] != 4:
        raise ValueError(f"bars_a must have shape (n, 4) = (x1, x2, y1, y2), got {a.shape}")
    symmetric = bars_b is None
    b = a if symmetric else np.ascontiguousarray(bars_b, dtype=float)
    if b.ndim != 2 or b.shape[1] != 4:
        raise ValueError(f"bars_b must have shape (n, 4) = (x1, x2, y1, y2), got {b.shape}")
    for name, r in (("bars_a", a), ("bars_b", b)):
        if not np.all(np.isfinite(r)) or np.any(r[:, 1] <= r[:, 0]) or np.any(r[:, 3] <= r[:, 2]):
            raise ValueError(f"{name}: every bar needs finite x1 < x2 and y1 < y2 [m]")
    if not far > 2.0:
        raise ValueError(f"far must exceed 2 bar sizes (rectangles must not overlap in the Gauss rule), got {far!r}")
    out = np.empty((a.shape[0], b.shape[0]))
    _fill_partial_inductance(a, b, symmetric, float(far), out)
    return out * (MU0 / (4.0 * np.pi))
