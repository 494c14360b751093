"""Convergence measures of a coupling iteration (preCICE's ``impl/*ConvergenceMeasure``, MasterSim's WRMS).

A measure looks at the residual r = G(u) − u of the accelerated coupling data and the new values G(u), and
says whether the iteration has converged (``norm(r, G(u)) ≤ limit``); :meth:`norm` is what the per-step log
records.

>>> import numpy as np
>>> m = WRMSMeasure(abs_tol=1e-6, rel_tol=1e-3)
>>> m.converged(np.array([1e-4]), np.array([1.0]))   # |r| / (1e-6 + 1e-3·1) ≈ 0.1 ≤ 1
True
>>> round(m.norm(np.array([1e-4]), np.array([1.0])), 4)
0.0999
"""

from __future__ import annotations

import numpy as np

from .config import ConvergenceConfig


class AbsoluteMeasure:
    """‖r‖₂ ≤ abs_tol."""

    def __init__(self, abs_tol: float):
        self.abs_tol = abs_tol
        self.limit = abs_tol  # converged iff norm ≤ limit

    def norm(self, residual: np.ndarray, values: np.ndarray) -> float:
        return float(np.linalg.norm(residual))

    def converged(self, residual: np.ndarray, values: np.ndarray) -> bool:
        return self.norm(residual, values) <= self.limit


class RelativeMeasure:
    """‖r‖₂ ≤ rel_tol·‖G(u)‖₂ (an all-zero G(u) converges only with r = 0)."""

    def __init__(self, rel_tol: float):
        self.rel_tol = rel_tol
        self.limit = rel_tol

    def norm(self, residual: np.ndarray, values: np.ndarray) -> float:
        scale = float(np.linalg.norm(values))
        r = float(np.linalg.norm(residual))
        return r / scale if scale > 0 else (0.0 if r == 0 else np.inf)

    def converged(self, residual: np.ndarray, values: np.ndarray) -> bool:
        return self.norm(residual, values) <= self.limit


class WRMSMeasure:
    """Weighted RMS: sqrt(mean((rᵢ / (abs_tol + rel_tol·|G(u)ᵢ|))²)) ≤ 1 (MasterSim; Hindmarsh et al. 2005)."""

    def __init__(self, abs_tol: float, rel_tol: float):
        self.abs_tol, self.rel_tol = abs_tol, rel_tol
        self.limit = 1.0

    def norm(self, residual: np.ndarray, values: np.ndarray) -> float:
        if residual.size == 0:
            return 0.0
        scaled = residual / (self.abs_tol + self.rel_tol * np.abs(values))
        return float(np.sqrt(scaled @ scaled / scaled.size))

    def converged(self, residual: np.ndarray, values: np.ndarray) -> bool:
        return self.norm(residual, values) <= self.limit


def make_measure(config: ConvergenceConfig):
    """The measure a :class:`ConvergenceConfig` describes."""
    if config.measure == "absolute":
        return AbsoluteMeasure(config.abs_tol)
    if config.measure == "relative":
        return RelativeMeasure(config.rel_tol)
    return WRMSMeasure(config.abs_tol, config.rel_tol)
