"""Convergence measures (master/convergence.py), with values checked by hand."""

import numpy as np
import pytest

from rebcosim.master.acceleration import Acceleration
from rebcosim.master.config import ConvergenceConfig
from rebcosim.master.convergence import AbsoluteMeasure, RelativeMeasure, WRMSMeasure, make_measure
from rebcosim.master.errors import ConfigError

R, Y = np.array([3e-6, 4e-6]), np.array([1.0, -2.0])  # ‖r‖ = 5e-6, ‖y‖ = √5


def test_absolute():
    assert AbsoluteMeasure(1e-5).norm(R, Y) == pytest.approx(5e-6, rel=1e-14)
    assert AbsoluteMeasure(1e-5).converged(R, Y) and not AbsoluteMeasure(4e-6).converged(R, Y)


def test_relative():
    assert RelativeMeasure(1e-5).norm(R, Y) == pytest.approx(5e-6 / np.sqrt(5), rel=1e-14)
    assert RelativeMeasure(3e-6).converged(R, Y) and not RelativeMeasure(2e-6).converged(R, Y)
    assert RelativeMeasure(1e-3).norm(np.zeros(2), np.zeros(2)) == 0.0


def test_wrms():
    # weights 1e-6 + 1e-6·|y| = (2e-6, 3e-6): sqrt(((3/2)² + (4/3)²)/2) = 1.4191...
    m = WRMSMeasure(abs_tol=1e-6, rel_tol=1e-6)
    assert m.norm(R, Y) == pytest.approx(np.sqrt((1.5**2 + (4 / 3) ** 2) / 2), rel=1e-12)
    assert not m.converged(R, Y) and WRMSMeasure(1e-5, 0.0).converged(R, Y)


def test_make_measure_and_errors():
    assert isinstance(make_measure(ConvergenceConfig(measure="relative", rel_tol=1e-3)), RelativeMeasure)
    with pytest.raises(ConfigError, match="convergence.measure = 'max'"):
        ConvergenceConfig(measure="max")
    with pytest.raises(ConfigError, match="convergence.abs_tol = -1"):
        ConvergenceConfig(abs_tol=-1)


# -- criterion = "error" on a loop with a slow mode (docs/theory/coupling.md §2.5) ----------------------------------
def _slow_loop_step(test_fmus, criterion, max_iterations=10, lam=0.9, tol_fraction=0.95, acceleration=None):
    """One Gauss–Seidel step em → mech of the 1-DOF mass (m = c = 1, x₀ = 1, at rest) under the algebraic force
    F = −kθ, held over H = 1 s: θ ↦ x(H) = x₀ cos ωH + λθ with λ = −k(1 − cos ωH)/c (docs/theory/coupling.md §2.4).
    k < 0 makes λ = 0.9: a slow mode. Aitken starting at ω = 1; an absolute tolerance of 0.95·|r₁| lets the
    second evaluation (|r₂| = λ|r₁|) pass the residual test. ``lam``, ``tol_fraction`` (the tolerance over |r₁|)
    and ``acceleration`` (one that replaces the scheme's) vary it. Returns (accepted x, fixed point x*, tolerance)."""
    from rebcosim.master.config import AccelerationConfig, Connection, SchemeConfig, StepConfig
    from rebcosim.master.cosim import CoSimulation
    from rebcosim.master.units import Unit

    H, x0 = 1.0, 1.0
    k = -lam / (1 - np.cos(H))
    r1 = x0 * (np.cos(H) + lam - 1)  # x(H) − x₀ of the first pass (θ = x₀)
    tol = tol_fraction * abs(r1)
    units = {
        "em": Unit("em", test_fmus["algebraic"], {"k": k}),
        "mech": Unit("mech", test_fmus["mass"], {"m": 1.0, "c": 1.0, "d": 0.0, "x0": x0, "v0": 0.0}),
    }
    conns = [Connection("em", ("F",), "mech", ("F",)), Connection("mech", ("x",), "em", ("theta",))]
    scheme = SchemeConfig(
        kind="gauss_seidel",
        order=("em", "mech"),
        iteration="tolerance",
        max_iterations=max_iterations,
        convergence=ConvergenceConfig(measure="absolute", abs_tol=tol, criterion=criterion),
        acceleration=AccelerationConfig(kind="aitken", initial_relaxation=1.0),
    )
    sim = CoSimulation(units, conns, scheme, StepConfig(H=H))
    if acceleration is not None:
        sim.acceleration = acceleration
        acceleration.initialize(sim.scheme.primary_size)
    sim.initialize(0.0, H)
    try:
        sim.advance()
    except Exception:
        sim.terminate()
        raise
    x = sim.outputs()["mech.x"]
    sim.terminate()
    return x, x0 * np.cos(H) / (1 - lam), tol


def test_the_residual_criterion_leaves_an_error_many_times_the_tolerance(test_fmus):
    # accepted after 2 evaluations: the error left is λ/(1 − λ)·|r₂| = 9·0.9|r₁| = 8.5 × the tolerance
    x, x_star, tol = _slow_loop_step(test_fmus, "residual")
    assert abs(x - x_star) == pytest.approx(0.9 / 0.1 * 0.9 / 0.95 * tol, rel=1e-9)


def test_the_error_criterion_bounds_the_error_left(test_fmus):
    # Aitken's ω after two residuals is 1/(1 − λ), exact on a scalar linear map: the third evaluation is at the
    # fixed point, to round-off
    x, x_star, tol = _slow_loop_step(test_fmus, "error")
    assert abs(x - x_star) <= 1e-9 * tol


def test_a_step_whose_error_estimate_stays_too_large_fails_and_says_so(test_fmus):
    # two evaluations allowed: the second passes the residual test (|r₂| = 0.9|r₁| ≤ 0.95|r₁|), its error estimate
    # (Aitken's (ω − 1)·r₂ = 9|r₂| = 8.5 × the tolerance) does not, and no third evaluation is left
    from rebcosim.master.errors import StepTooSmall

    with pytest.raises(StepTooSmall, match="estimate of the error left is not"):
        _slow_loop_step(test_fmus, "error", max_iterations=2)


def test_an_unknown_criterion_is_refused():
    with pytest.raises(ConfigError, match="convergence.criterion = 'maybe'"):
        ConvergenceConfig(criterion="maybe")


class _NoProgress(Acceleration):
    """An acceleration that learns, whose updates repeat the last input (a secant model that has stopped helping) and
    whose restart is one plain pass from the best evaluation: only the master's restart rule moves the iteration."""

    learns = True

    def __init__(self):
        self.restarts = 0

    def accelerate(self, u, g):
        return u.copy()

    def restart(self, u, g):
        self.restarts += 1
        return g.copy()


def test_an_iteration_stagnating_far_from_the_tolerance_is_restarted(test_fmus):
    # λ = 0.1 and a tolerance of |r₁|/20: the best residual stays 20 × the tolerance while the updates repeat it;
    # two evaluations without a lower one (master/cosim.py STAGNATION) restart from the best, a plain pass
    # (|r| → λ|r|) each: |r₁| → 0.1|r₁| (still 2 × the tolerance) → 0.01|r₁|, converged at the 7th evaluation
    acc = _NoProgress()
    x, x_star, tol = _slow_loop_step(test_fmus, "residual", lam=0.1, tol_fraction=0.05, acceleration=acc)
    assert acc.restarts == 2
    # the accepted G(u) after a residual |r| ≤ 0.01|r₁| is λ/(1 − λ)·|r| from the fixed point
    assert abs(x - x_star) <= 0.1 / 0.9 * 0.01 / 0.05 * tol * (1 + 1e-9)
