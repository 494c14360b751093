"""Reference solutions the SPH mechanics is tested against (docs/theory/sph.md §6), as code.

>>> round(gray_plate_period(0.2, 0.02, 2e6, 0.3975, 1000.0), 4)  # docs/theory/sph.md §6.1: T = 0.2541 s
0.2541
>>> round(torsion_beta(4.0), 3)  # St-Venant J = β b t³, b/t = 4 (docs/theory/sph.md §6.3: 0.281)
0.281
"""

from __future__ import annotations

import math

import numpy as np

KAPPA_RECT = 5.0 / 6.0  # Timoshenko shear coefficient of a rectangle


def timoshenko_cantilever_tip(load: float, length: float, young: float, shear: float, inertia: float, area: float,
                              kappa: float = KAPPA_RECT) -> float:  # fmt: skip
    """Tip deflection [m] of a cantilever under a tip shear ``load`` [N]: δ = PL³/(3EI) + PL/(κGA).

    length [m], young E [Pa], shear G [Pa], inertia I [m⁴], area A [m²], kappa [-] (5/6, parabolic shear).
    """
    return load * length**3 / (3.0 * young * inertia) + load * length / (kappa * shear * area)


def clamped_clamped_midspan(q: float, length: float, young: float, shear: float, inertia: float, area: float,
                            kappa: float = KAPPA_RECT) -> float:  # fmt: skip
    """Mid-span deflection [m] under a uniform load q [N/m]: δ = qL⁴/(384EI) + qL²/(8κGA) (docs/theory/sph.md §6.3)."""
    return q * length**4 / (384.0 * young * inertia) + q * length**2 / (8.0 * kappa * shear * area)


def gray_plate_period(length: float, thickness: float, young: float, nu: float, density: float,
                      kl: float = 1.875) -> float:  # fmt: skip
    """First period [s] of the Gray (2001) plate, plane strain: ω² = E H² k⁴/(12ρ(1−ν²)), k = kL/L.

    length L [m], thickness H [m], young E [Pa], nu ν [-], density ρ [kg/m³]; kL = 1.875 (first clamped–free
    mode). [Gray2001] J. P. Gray, J. J. Monaghan, R. P. Swift, CMAME 190 (2001) 6641–6662.
    """
    k = kl / length
    omega = math.sqrt(young * thickness**2 * k**4 / (12.0 * density * (1.0 - nu**2)))
    return 2.0 * math.pi / omega


def gray_plate_velocity(x, length: float, amplitude: float, kl: float = 1.875) -> np.ndarray:
    """Initial transverse velocity [m/s] of the first cantilever mode at distance x [m] from the root.

    v_y = amplitude · (M(cos kx − cosh kx) − N(sin kx − sinh kx))/Q, M = sin kL + sinh kL,
    N = cos kL + cosh kL, Q = 2(cos kL sinh kL − sin kL cosh kL) [Gray2001; PySPH ``oscillating_plate``];
    ``amplitude`` [m/s] is V_f c0 there.
    """
    k = kl / length
    m = math.sin(kl) + math.sinh(kl)
    n = math.cos(kl) + math.cosh(kl)
    q = 2.0 * (math.cos(kl) * math.sinh(kl) - math.sin(kl) * math.cosh(kl))
    kx = k * np.asarray(x, dtype=float)
    return amplitude * (m * (np.cos(kx) - np.cosh(kx)) - n * (np.sin(kx) - np.sinh(kx))) / q


def plastic_moment(sigma_y: float, width: float, height: float) -> float:
    """Fully plastic moment of a rectangle [N·m]: M_p = σ_y b h²/4 (bending across h); first yield is ⅔ M_p."""
    return sigma_y * width * height**2 / 4.0


def torsion_beta(aspect: float, terms: int = 50) -> float:
    """St-Venant torsion constant factor β(b/t) with J = β b t³ (Timoshenko & Goodier §109):

    β = ⅓ [1 − (192/π⁵)(t/b) Σ_{n odd} tanh(nπb/(2t))/n⁵]; β(1) = 0.141, β(4) = 0.281, β(∞) = ⅓.
    """
    if not aspect >= 1.0:
        raise ValueError(f"aspect b/t must be ≥ 1, got {aspect!r}")
    s = sum(math.tanh(n * math.pi * aspect / 2.0) / n**5 for n in range(1, 2 * terms, 2))
    return (1.0 - 192.0 / math.pi**5 / aspect * s) / 3.0
