"""What value an input gets over a macro-step [tₙ, tₙ + H] (docs/theory/coupling.md §1, the holds).

FMI 2.0 co-simulation inputs are piecewise constant unless the unit can interpolate. pythonfmu units cannot
take input derivatives (fmi2SetRealInputDerivatives returns fmi2Error, docs/theory/coupling.md §5.2 pitfall 3), so our
units have a string parameter ``input_hold``: with ``"interpolate"`` the unit treats the value set before
``doStep(t, H)`` as the value at t + H and ramps linearly from its previous input (docs/design.md §3.3).

A hold computes the value to set from the *latest* value of the signal (the iterate, or a new output of a unit
already stepped in this Gauss–Seidel pass: ``fresh``), its value uₙ at tₙ and uₙ₋₁ at tₙ₋₁:

- :class:`ZeroOrderHold` — the latest value, held constant (ZOH of the old value in explicit Jacobi, of the
  new value in Gauss–Seidel, of the end value in iterations).
- :class:`Interpolation` — the latest value as the end value of a ramp (the unit in ``interpolate`` mode);
  a unit without ``input_hold`` falls back to ZOH of the end value.
- :class:`Extrapolation` — a stale value is extrapolated to first order, u(tₙ + s) ≈ uₙ + (uₙ − uₙ₋₁)s/Hₙ₋₁:
  an interpolating unit gets the extrapolated end value (s = H) and ramps to it; a ZOH unit gets the mean of
  the extrapolation over the step (s = H/2), which is second-order for state outputs (the input error
  integrates to O(H³) per step). Fresh values are set as they are. Global error O(H²) (Arnold, Clauß &
  Schierz 2013) for Jacobi; with Gauss–Seidel the fresh values are held constant unless the unit ramps, which
  leaves the scheme first order (measured: 1.00 with ZOH units, tests/master/test_oscillator.py).

>>> import numpy as np
>>> out = np.zeros(1)
>>> Extrapolation(interpolating=True).value(np.array([2.0]), False, np.array([2.0]), np.array([1.0]), 0.5, 1.0, out)
>>> float(out[0])                                   # 2 + (2 − 1)·0.5/1
2.5
"""

from __future__ import annotations

import numpy as np


class ZeroOrderHold:
    """Hold the latest value constant over the step."""

    unit_mode = "zoh"
    uses_history = False  # value() needs uₙ, uₙ₋₁ (the scheme skips the call when not)

    def __init__(self, interpolating: bool = False):
        self.interpolating = interpolating

    def value(self, latest, fresh, current, previous, H, H_prev, out) -> None:
        """Write into ``out`` the value to set before doStep(tₙ, H). Arrays [signal units]; times [s]."""
        out[...] = latest


class Interpolation(ZeroOrderHold):
    """The latest value is the end value of a linear ramp inside the unit (``input_hold = "interpolate"``)."""

    unit_mode = "interpolate"


class Extrapolation(ZeroOrderHold):
    """First-order extrapolation of stale values (see the module docstring)."""

    unit_mode = "interpolate"
    uses_history = True

    def value(self, latest, fresh, current, previous, H, H_prev, out) -> None:
        if fresh or previous is None or H_prev is None:
            out[...] = latest
            return
        s = H if self.interpolating else 0.5 * H
        np.multiply(current - previous, s / H_prev, out=out)
        out += current


def make_hold(kind: str, interpolating: bool):
    """The hold for one target unit: ``kind`` from SchemeConfig.hold, ``interpolating`` whether the unit has
    ``input_hold`` (and so will be put in ``interpolate`` mode when the hold asks for it)."""
    cls = {"zoh": ZeroOrderHold, "interpolate": Interpolation, "extrapolate": Extrapolation}[kind]
    return cls(interpolating=interpolating)
