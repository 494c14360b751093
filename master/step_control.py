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

    def hold_error(
        self, u_next: np.ndarray, u_now: np.ndarray, u_prev: np.ndarray, H: float, H_prev: float, hold: str
    ) -> float:
        """Normalised error of the held input over the step tₙ → tₙ₊₁ = tₙ + H (≤ 1: acceptable).

        The parabola through (tₙ₋₁, u_prev), (tₙ, u_now), (tₙ₊₁, u_next) stands for the input's true path; the
        estimate is the largest deviation from it of what the hold fed the unit, with
        d = u_next − u_now − (H/H_prev)(u_now − u_prev) (the miss of the line through the last two points):

        - ``interpolate`` (the chord from u_now to u_next): H²|u''|/8 = |d|·H / (4(H + H_prev));
        - ``extrapolate`` (the line through the last two points): |d|, at tₙ₊₁;
        - ``zoh`` (u_now held): |u_next − u_now|, at tₙ₊₁ (first order: the step itself).

        measured as a WRMS norm with abs_tol + rel_tol·|u_next| (the estimate of Schierz, Arnold & Clauß 2012 for a
        co-simulation's communication step, from the extrapolation error of the coupled inputs).

        >>> from rebcosim.master.config import StepConfig
        >>> c = StepController(StepConfig(H=1.0, abs_tol=1e-3, rel_tol=0.0), order=2)
        >>> u = lambda t: np.array([0.5 * t**2])   # u'' = 1: the chord over H = 1 misses it by 1/8
        >>> round(c.hold_error(u(2.0), u(1.0), u(0.0), 1.0, 1.0, "interpolate") * 1e-3, 9)
        0.125
        """
        c = self.config
        if u_next.size == 0:
            return 0.0
        if hold == "zoh":
            deviation = u_next - u_now
        else:
            deviation = u_next - u_now - (H / H_prev) * (u_now - u_prev)
            if hold == "interpolate":
                deviation = deviation * (H / (4.0 * (H + H_prev)))
        weights = c.abs_tol + c.rel_tol * np.abs(u_next)
        return float(np.sqrt(np.mean((deviation / weights) ** 2)))

    def shorter(self, H: float, error: float) -> float:
        """The step [s] to take again after a step H [s] whose hold error ``error`` > 1: H·clip(safety·e^{−1/2},
        factor_min, 1) (the hold error of an interpolating hold scales as H²), not below H_min."""
        c = self.config
        return max(c.H_min, H * min(1.0, max(c.factor_min, c.safety * error**-0.5)))

    def propose(self, H: float, error: float) -> float:
        """Next step size [s] after a step H [s] with normalised error ``error``."""
        c = self.config
        if error <= 0:
            factor = c.factor_max
        else:
            factor = min(c.factor_max, max(c.factor_min, c.safety * error ** (-1.0 / (self.order + 1))))
        return min(c.H_max, H * factor)
