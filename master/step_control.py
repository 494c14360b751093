"""Macro-step control by step doubling (Richardson extrapolation), as MasterSim's ``EM_STEP_DOUBLING`` and
OMSimulator's ``mav2`` (docs/theory/coupling.md §4).

One step H and two steps H/2 from the same state give coupling values y_H and y_{H/2,H/2}. For a scheme of
order p (global error O(Hᵖ), local O(H^{p+1})) the local error of the fine result is about

    e ≈ ‖y_H − y_{H/2,H/2}‖ / (2ᵖ − 1),

measured here as a WRMS norm with the step's abs_tol/rel_tol (e ≤ 1: accept), and the next step is

    H_new = H · clip(safety · e^{−1/(p+1)}, factor_min, factor_max),  bounded by [H_min, H_max]

(Hairer, Nørsett & Wanner I, §II.4).

>>> from rebcosim.master.config import StepConfig
>>> import numpy as np
>>> c = StepController(StepConfig(mode="adaptive", H=0.1, abs_tol=1e-3, rel_tol=0.0), order=1)
>>> round(c.error(np.array([1.0]), np.array([1.001])), 9)      # 1e-3 / (2¹ − 1) / 1e-3
1.0
>>> round(c.propose(0.1, 0.25), 6)                    # 0.1 · 0.9 · 0.25^(−1/2)
0.18
"""

from __future__ import annotations

import numpy as np

from .config import StepConfig


class StepController:
    """Error estimate and step proposal for step doubling; ``order`` p of the coupling scheme."""

    def __init__(self, config: StepConfig, order: int):
        self.config = config
        self.order = config.order or order

    def error(self, coarse: np.ndarray, fine: np.ndarray) -> float:
        """Normalised local error estimate of the fine result (≤ 1: acceptable)."""
        c = self.config
        if coarse.size == 0:
            return 0.0
        weights = c.abs_tol + c.rel_tol * np.abs(fine)
        wrms = float(np.sqrt(np.mean(((coarse - fine) / weights) ** 2)))
        return wrms / (2.0**self.order - 1.0)

    def propose(self, H: float, error: float) -> float:
        """Next step size [s] after a step H [s] with normalised error ``error``."""
        c = self.config
        if error <= 0:
            factor = c.factor_max
        else:
            factor = min(c.factor_max, max(c.factor_min, c.safety * error ** (-1.0 / (self.order + 1))))
        return min(c.H_max, H * factor)
