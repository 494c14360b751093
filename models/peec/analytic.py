"""Analytic references for thin superconducting strips, rectangles and disks (docs/theory/peec.md §5), as code.

Notation: strip of half-width a [m], sheet critical current Kc [A/m], B_d = μ0 Kc/π [T], h = B⊥/B_d. Bean
(n → ∞) formulas after [BI1993], [Zeldov1994]; the power-law steady ramp is exact for an infinite strip once
dK/dt = 0; creep after [GB1994]; disk after [CS1994]; transport loss after [Norris1970].

References
----------
[BI1993] E. H. Brandt, M. Indenbom, PRB 48, 12893 (1993).
[Zeldov1994] E. Zeldov, J. R. Clem, M. McElfresh, M. Darwin, PRB 49, 9802 (1994).
[GB1994] A. Gurevich, E. H. Brandt, PRL 73, 178 (1994).
[CS1994] J. R. Clem, A. Sanchez, PRB 50, 9355 (1994).
[Norris1970] W. T. Norris, J. Phys. D 3, 489 (1970).

>>> round(float(bean_strip_moment(0.5 * penetration_field(2e5), 2e5, 2e-3)), 4)  # T4 of docs/theory/peec.md §5
0.3697
>>> round(float(powerlaw_strip_moment(2e-3, 5.15e-3, 2e5, 1e-4, 25.0)), 4)  # T5
0.7161
>>> round(float(rectangle_roof_moment(2e5, 2e-3, 22.5e-3)) * 0.8952, 5)  # T8: roof × steady-ramp factor
0.03127
"""

from __future__ import annotations

import numpy as np

from ..common.materials import MU0


def penetration_field(kc: float) -> float:
    """B_d = μ0 Kc/π [T] of a thin strip; kc [A/m]."""
    return MU0 * kc / np.pi


def meissner_strip_moment(b_perp: float, a: float) -> float:
    """Meissner moment per unit length m' = π a² B⊥/μ0 [A·m] (magnitude); b_perp [T], a [m]."""
    return np.pi * a * a * b_perp / MU0


def bean_flux_front(b_perp: float, kc: float, a: float) -> float:
    """Flux-front position b = a / cosh(B⊥/B_d) [m] [BI1993]."""
    return a / np.cosh(b_perp / penetration_field(kc))


def bean_strip_current(x, b_perp: float, kc: float, a: float):
    """Sheet current K(x) [A/m] of the virgin Bean strip at field b_perp [T], positions x [m] [BI1993].

    K = (2Kc/π) arctan(c x/√(b² − x²)) for |x| < b, Kc sign x for b ≤ |x| ≤ a; c = tanh h, b = a/cosh h.
    """
    x = np.asarray(x, float)
    h = b_perp / penetration_field(kc)
    b, c = a / np.cosh(h), np.tanh(h)
    inner = np.abs(x) < b
    out = kc * np.sign(x)
    xi = x[inner] if x.ndim else x
    if np.any(inner):
        val = 2 * kc / np.pi * np.arctan(c * xi / np.sqrt(b * b - xi * xi))
        if x.ndim:
            out = np.where(inner, 0.0, out)
            out[inner] = val
        else:
            out = val
    return out


def bean_strip_moment(b_perp: float, kc: float, a: float) -> float:
    """Virgin moment per unit length m' = Kc a² tanh(B⊥/B_d) [A·m] (magnitude) [BI1993]."""
    return kc * a * a * np.tanh(b_perp / penetration_field(kc))


def bean_strip_descending(b_perp: float, b_max: float, kc: float, a: float) -> float:
    """Moment per unit length on the descending branch from b_max [T] (diamagnetic sign convention, m' > 0
    while screening an increasing field): m'(b_max) − 2 m'((b_max − b)/2) with the virgin curve [BI1993]."""
    return bean_strip_moment(b_max, kc, a) - 2.0 * bean_strip_moment(0.5 * (b_max - b_perp), kc, a)


def bean_reversal_drop(kc: float) -> float:
    """Field drop after a saturating maximum at which the Bean moment crosses zero: ln 3 · B_d [T]."""
    return np.log(3.0) * penetration_field(kc)


def bean_strip_loss(b_max: float, kc: float, a: float) -> float:
    """Loss per cycle and unit length, field amplitude b_max [T]: 4μ0a²Kc H_m[(2/h) ln cosh h − tanh h] [J/m]."""
    h = b_max / penetration_field(kc)
    return 4 * MU0 * a * a * kc * (b_max / MU0) * ((2 / h) * np.log(np.cosh(h)) - np.tanh(h))


def powerlaw_strip_current(x, rate: float, kc: float, ec: float, n: float):
    """Steady-ramp sheet current K(x) = Kc sign(x) (|x| Ḃ⊥/Ec)^{1/n} [A/m]; rate Ḃ⊥ [T/s]."""
    x = np.asarray(x, float)
    return kc * np.sign(x) * (np.abs(x) * abs(rate) / ec) ** (1.0 / n)


def powerlaw_strip_moment(a: float, rate: float, kc: float, ec: float, n: float) -> float:
    """Steady-ramp moment per unit length Kc a² (aḂ⊥/Ec)^{1/n} · 2n/(2n+1) [A·m] (magnitude)."""
    return kc * a * a * (a * abs(rate) / ec) ** (1.0 / n) * 2 * n / (2 * n + 1)


def creep_exponent(n: float) -> float:
    """Late-time d ln m / d ln t after the ramp stops: −1/(n − 1) [GB1994]."""
    return -1.0 / (n - 1.0)


def rectangle_roof_moment(kc: float, a: float, b: float) -> float:
    """Saturated Bean moment of a thin 2a × 2b rectangle (a ≤ b), roof pattern T = Kc·distance to the edge:
    m = 2 Kc a² (b − a/3) [A·m²]."""
    return 2.0 * kc * a * a * (b - a / 3.0)


def disk_moment(b_perp: float, kc: float, radius: float) -> float:
    """Bean thin disk [CS1994]: H_d = Kc/2, m = (8/3) R³ H_a S(h), S = [arccos(1/cosh h) + sinh h/cosh² h]/(2h)."""
    h = (b_perp / MU0) / (kc / 2.0)
    s = (np.arccos(1.0 / np.cosh(h)) + np.sinh(h) / np.cosh(h) ** 2) / (2.0 * h)
    return 8.0 / 3.0 * radius**3 * (b_perp / MU0) * s


def norris_strip_loss(current: float, ic: float) -> float:
    """Transport loss per cycle and length of a strip [Norris1970]: (μ0Ic²/π)[(1−F)ln(1−F) + (1+F)ln(1+F) − F²]."""
    f = current / ic
    return MU0 * ic * ic / np.pi * ((1 - f) * np.log(1 - f) + (1 + f) * np.log(1 + f) - f * f)
