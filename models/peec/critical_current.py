"""Sheet critical current Kc(B∥, B⊥) = Jc·d [A/m] of the REBCO layer (docs/theory/peec.md §4).

Anisotropic Kim law [PardoGrilli2012]:

.. math::

    K_c = \\frac{K_{c0}}{(1 + \\sqrt{k^2 B_\\parallel^2 + B_\\perp^2}/B_0)^{\\alpha}}

with B∥ the field component along the (rotated) tape width and B⊥ the normal one. Any plain callable
``f(b_par, b_perp) -> Kc`` (arrays in tesla → A/m, same shape) can stand in for it.

References
----------
[PardoGrilli2012] E. Pardo, F. Grilli, SuST 25, 014008 (2012), arXiv:1109.2747.

>>> kc = KimCriticalCurrent.preset("4.2K")
>>> round(float(kc(5.0 * np.cos(np.deg2rad(18)), 5.0 * np.sin(np.deg2rad(18)))) / 1e5, 2)  # peec.md §4
2.22
>>> round(float(kc(0.0, 0.0)) * 4e-3)   # Ic = Kc0·w at zero field [A]
1200
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..common.errors import ModelInputError

# Parameter sets of docs/theory/peec.md §4: (Kc0 [A/m], B0 [T], alpha [-], k [-])
PRESETS = {
    "77K": (3.0e4, 0.113, 0.787, 0.25),  # Bean Ic = Kc0·w = 120 A; B0, α fitted to MEMEP3Dtool JcBload.txt
    "4.2K": (3.0e5, 3.3, 0.65, 0.25),  # default: lift 10 at B = 0, corridor of the PROCESS 4.2 K fits (±30 %)
}


@dataclass(frozen=True)
class KimCriticalCurrent:
    """Anisotropic Kim law (module docstring).

    kc0 : float — sheet critical current at zero field [A/m]
    b0 : float — Kim field [T]
    alpha : float — Kim exponent [-]
    k : float — anisotropy factor applied to the parallel field [-]
    """

    kc0: float = 3.0e5
    b0: float = 3.3
    alpha: float = 0.65
    k: float = 0.25

    def __post_init__(self):
        for name, low in (("kc0", 0.0), ("b0", 0.0)):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > low):
                raise ModelInputError(f"KimCriticalCurrent.{name} must be positive and finite, got {value!r}")
        if not (np.isfinite(self.alpha) and self.alpha >= 0):
            raise ModelInputError(f"KimCriticalCurrent.alpha must be ≥ 0, got {self.alpha!r}")
        if not (np.isfinite(self.k) and self.k >= 0):
            raise ModelInputError(f"KimCriticalCurrent.k must be ≥ 0, got {self.k!r}")

    @classmethod
    def preset(cls, name: str) -> KimCriticalCurrent:
        """The ``"77K"`` or ``"4.2K"`` parameter set of docs/theory/peec.md §4."""
        if name not in PRESETS:
            raise ModelInputError(f"critical-current preset {name!r} unknown; have {sorted(PRESETS)}")
        return cls(*PRESETS[name])

    def __call__(self, b_par, b_perp):
        """Kc [A/m] for field components b_par, b_perp [T] (signs do not matter)."""
        b_eff = np.sqrt((self.k * np.asarray(b_par)) ** 2 + np.asarray(b_perp) ** 2)
        return self.kc0 / (1.0 + b_eff / self.b0) ** self.alpha


@dataclass(frozen=True)
class ConstantCriticalCurrent:
    """Field-independent Kc [A/m] (Bean / Brandt–Indenbom reference cases).

    kc : float — sheet critical current [A/m]
    """

    kc: float

    def __post_init__(self):
        if not (np.isfinite(self.kc) and self.kc > 0):
            raise ModelInputError(f"ConstantCriticalCurrent.kc must be positive and finite [A/m], got {self.kc!r}")

    def __call__(self, b_par, b_perp):
        return np.full(np.broadcast(np.asarray(b_par), np.asarray(b_perp)).shape, float(self.kc))


def evaluate(law: Callable, b_par: np.ndarray, b_perp: np.ndarray) -> np.ndarray:
    """Call a Kc law and check what it returns: an array of b_par's shape, finite and positive [A/m]."""
    try:
        kc = np.asarray(law(b_par, b_perp), dtype=float)
    except Exception as exc:  # a user's callable failed: say which one, keep the cause
        raise ModelInputError(f"critical_current {law!r} failed on arrays of shape {b_par.shape}: {exc}") from exc
    if kc.shape != b_par.shape:
        kc = np.broadcast_to(kc, b_par.shape).copy() if kc.ndim == 0 else kc
    if kc.shape != b_par.shape:
        raise ModelInputError(f"critical_current returned shape {kc.shape}, expected {b_par.shape}")
    if not np.all(np.isfinite(kc)) or np.any(kc <= 0):
        bad = float(kc[~(np.isfinite(kc) & (kc > 0))][0])
        raise ModelInputError(f"critical_current must return finite Kc > 0 [A/m], got {bad!r}")
    return kc
