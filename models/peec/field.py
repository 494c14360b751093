"""External field history: B(t) (cos α ŷ + sin α ẑ), piecewise linear in t (docs/design.md §1).

The field lies in the cross-section plane at angle α to the reference width direction ŷ. Loop k, rotated by θ_k,
sees the normal component B sin(α − θ_k) and the parallel one B cos(α − θ_k). Before the first table time the
field is the first value; after the last it holds the last value.

>>> f = FieldHistory.seed_cycle(peak=5.0, rate=1.0 / 60, angle=np.deg2rad(18))
>>> float(f.b(150.0)), float(f.b(450.0)), f.breakpoints.tolist()
(2.5, 2.5, [0.0, 300.0, 600.0])
>>> FieldHistory.ramp(2.0, 120.0).rate(60.0)
0.016666666666666666
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..common.errors import ModelInputError


@dataclass(frozen=True)
class FieldHistory:
    """Piecewise-linear B(t) at a fixed angle.

    times : (m,) float — strictly increasing table times [s]
    values : (m,) float — field magnitude B at those times [T] (signed: negative reverses the field)
    angle : float — α, field angle to the reference width direction ŷ in the y–z plane [rad]
    """

    times: np.ndarray
    values: np.ndarray
    angle: float = 0.0

    def __post_init__(self):
        times = np.array(self.times, dtype=float).ravel()
        values = np.array(self.values, dtype=float).ravel()
        if times.size < 1 or times.size != values.size:
            raise ModelInputError(
                f"FieldHistory: times and values need the same length ≥ 1, got {times.size}, {values.size}"
            )
        if not (np.all(np.isfinite(times)) and np.all(np.isfinite(values))):
            raise ModelInputError("FieldHistory: times [s] and values [T] must be finite")
        if np.any(np.diff(times) <= 0):
            raise ModelInputError(f"FieldHistory: times must increase strictly, got {times.tolist()}")
        if not np.isfinite(self.angle):
            raise ModelInputError(f"FieldHistory: angle must be finite [rad], got {self.angle!r}")
        times.flags.writeable = False
        values.flags.writeable = False
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "values", values)
        object.__setattr__(self, "angle", float(self.angle))

    @classmethod
    def table(cls, times, values, angle: float = 0.0) -> FieldHistory:
        """Any piecewise-linear history: times [s], values [T], angle [rad]."""
        return cls(np.asarray(times, float), np.asarray(values, float), angle)

    @classmethod
    def ramp(cls, peak: float, duration: float, angle: float = 0.0, start: float = 0.0) -> FieldHistory:
        """0 → peak [T] linearly over duration [s] from ``start`` [s], then held (poster: 2 T in 120 s)."""
        if not duration > 0:
            raise ModelInputError(f"FieldHistory.ramp: duration must be positive [s], got {duration!r}")
        return cls(np.array([start, start + duration]), np.array([0.0, peak]), angle)

    @classmethod
    def seed_cycle(cls, peak: float = 5.0, rate: float = 1.0 / 60, angle: float = np.deg2rad(18)) -> FieldHistory:
        """0 → peak → 0 at ±rate [T/s] (seed: 5 T at 1 T/min, 600 s), angle α [rad]."""
        if not (rate > 0 and peak != 0):
            raise ModelInputError(
                f"FieldHistory.seed_cycle: need rate > 0 [T/s] and peak ≠ 0 [T], got {rate!r}, {peak!r}"
            )
        rise = abs(peak) / rate
        return cls(np.array([0.0, rise, 2.0 * rise]), np.array([0.0, peak, 0.0]), angle)

    @property
    def breakpoints(self) -> np.ndarray:
        """Table times [s], where the rate may jump; the integrator never steps across one."""
        return self.times

    @property
    def end(self) -> float:
        """Last table time [s]."""
        return float(self.times[-1])

    def b(self, t):
        """Field magnitude B(t) [T]."""
        return np.interp(t, self.times, self.values)

    def rate(self, t: float, side: str = "right") -> float:
        """dB/dt [T/s] just after (``side="right"``) or just before (``"left"``) time t [s]."""
        if self.times.size == 1:
            return 0.0
        idx = np.searchsorted(self.times, t, side=side) - 1
        if idx < 0 or idx >= self.times.size - 1:
            return 0.0
        return float((self.values[idx + 1] - self.values[idx]) / (self.times[idx + 1] - self.times[idx]))

    def next_breakpoint(self, t: float) -> float:
        """First table time strictly after t [s] (inf if none)."""
        idx = np.searchsorted(self.times, t, side="right")
        return float(self.times[idx]) if idx < self.times.size else np.inf

    def components(self, t: float, theta):
        """(B∥, B⊥) [T] in the frame rotated by θ [rad]: B cos(α − θ), B sin(α − θ)."""
        b = self.b(t)
        phi = self.angle - np.asarray(theta)
        return b * np.cos(phi), b * np.sin(phi)
