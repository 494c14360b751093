"""Macro-step control: step doubling, step cuts on fmi2Discard, recovery, and the abort below H_min."""

import numpy as np
import pytest

from rebcosim.master.config import StepConfig
from rebcosim.master.errors import ConfigError, StepTooSmall
from rebcosim.master.oscillator_units.oscillator import oscillator
from rebcosim.master.step_control import StepController

WINDOW = {"discard_start": 0.3, "discard_stop": 0.35, "discard_max_step": 0.004}  # s1 discards H > 4 ms there


def test_controller_formula():
    """H_new = H·clip(s·e^{−1/(p+1)}, f_min, f_max) (Hairer–Wanner I §II.4) and e = WRMS/(2^p − 1)."""
    c = StepController(StepConfig(mode="adaptive", H=0.1, abs_tol=1e-3, rel_tol=0.0, H_max=1.0), order=2)
    assert c.error(np.array([0.0]), np.array([3e-3])) == pytest.approx(1.0)  # 3e-3 / 1e-3 / (2² − 1)
    assert c.propose(0.1, 1 / 8) == pytest.approx(0.1 * 0.9 * 2)  # 8^{1/3} = 2
    assert c.propose(0.1, 1e6) == pytest.approx(0.1 * 0.2)  # factor_min bounds the cut
    assert c.propose(0.1, 1e-12) == pytest.approx(0.1 * 2.0)  # factor_max bounds the growth


def test_adaptive_error_estimate_tracks_tolerance(test_fmus):
    """Step doubling keeps each accepted step's estimate ≤ 1, and a 100× tighter tolerance gives smaller steps
    by about 100^{1/(p+1)} = 10 for ZOH (p = 1): the step size scales as tol^{1/2}."""
    mean_H = {}
    for tol in (1e-2, 1e-4):
        sim = oscillator(
            test_fmus, kind="gauss_seidel", H=1e-3, step_mode="adaptive", step_kw={"abs_tol": tol, "rel_tol": 0.0}
        )
        sim.initialize(0.0, 1.0)
        sim.run()
        sim.terminate()
        assert all(r.error <= 1.0 for r in sim.records)
        mean_H[tol] = np.mean([r.H for r in sim.records[5:]])
    ratio = mean_H[1e-2] / mean_H[1e-4]
    assert 5 < ratio < 20  # 10 within the controller's quantisation (safety, growth limit)


def test_adaptive_cuts_on_discard_and_recovers(test_fmus):
    sim = oscillator(
        test_fmus, kind="gauss_seidel", H=0.02, step_mode="adaptive", s1_extra=WINDOW, step_kw={"abs_tol": 1e-3}
    )
    sim.initialize(0.0, 1.0)
    sim.run()
    sim.terminate()
    assert sim.t == 1.0
    assert sum(r.rejected for r in sim.records) >= 1
    for r in sim.records:
        t0 = r.t - r.H
        if t0 < WINDOW["discard_stop"] and r.t > WINDOW["discard_start"]:
            assert r.H <= 2 * WINDOW["discard_max_step"] + 1e-15  # the fine half-steps are ≤ 4 ms
    assert max(r.H for r in sim.records if r.t > 0.5) > 4 * WINDOW["discard_max_step"]  # recovered


def test_fixed_step_cuts_and_returns_to_H(test_fmus):
    sim = oscillator(test_fmus, kind="jacobi", H=0.01, s1_extra=WINDOW, step_kw={"H_min": 1e-4})
    sim.initialize(0.0, 0.5)
    sim.run()
    sim.terminate()
    Hs = np.array([r.H for r in sim.records])
    ts = np.array([r.t for r in sim.records])
    assert Hs[ts <= 0.3].max() == pytest.approx(0.01) and Hs[(ts > 0.3) & (ts <= 0.35)].max() <= 0.004
    assert Hs[-1] == pytest.approx(0.01)  # back to H after the window
    assert sim.t == 0.5


def test_abort_below_H_min_names_the_cause(test_fmus):
    window = {**WINDOW, "discard_max_step": 1e-5}
    sim = oscillator(test_fmus, kind="jacobi", H=0.01, s1_extra=window, step_kw={"H_min": 1e-4})
    sim.initialize(0.0, 1.0)
    with pytest.raises(
        StepTooSmall, match=r"H_min = 0\.0001 s; last failure: unit 's1': fmi2DoStep returned fmi2Discard"
    ):
        sim.run()
    sim.terminate()
    assert 0.29 < sim.t <= 0.3  # stopped at the window, with every step before it accepted


def test_step_config_errors():
    with pytest.raises(ConfigError, match=r"step: need H_min ≤ H ≤ H_max"):
        StepConfig(H=1e-3, H_min=1e-2)
    with pytest.raises(ConfigError, match="step.mode = 'variable'"):
        StepConfig(mode="variable")
    with pytest.raises(ConfigError, match="step.H = -1"):
        StepConfig(H=-1)


def test_first_steps_grow_with_the_time_since_the_start(test_fmus):
    """``H_start``: the steps grow with the time since the start, so the step ends are t₀ + H_start·2ᵏ up to H
    (nested: a run at H_start/4 passes through each of them), then the grid t₀ + k·H."""
    with pytest.raises(ConfigError, match=r"H_min ≤ H_start ≤ H_max"):
        StepConfig(H=0.08, H_start=0.005, H_min=0.01)
    assert StepConfig(H=0.08).H_start == 0.08
    sim = oscillator(test_fmus, kind="jacobi", H=0.08, step_kw={"H_start": 0.01, "H_min": 0.01})
    sim.initialize(0.0, 0.4)
    sim.run()
    sim.terminate()
    ts = [r.t for r in sim.records]
    assert ts == pytest.approx([0.01, 0.02, 0.04, 0.08, 0.16, 0.24, 0.32, 0.4], abs=1e-12)
    sim = oscillator(test_fmus, kind="jacobi", H=0.06, step_kw={"H_start": 0.01, "H_min": 0.01})
    sim.initialize(0.0, 0.12)
    sim.run()
    sim.terminate()
    assert [r.t for r in sim.records] == pytest.approx([0.01, 0.02, 0.04, 0.06, 0.12], abs=1e-12)  # 0.08 > H


def _hold_error_run(test_fmus, abs_tol):
    sim = oscillator(
        test_fmus,
        kind="gauss_seidel",
        hold="interpolate",
        iteration="tolerance",
        max_iterations=20,
        tol=1e-10,
        H=0.05,
        step_kw={"error": "hold", "abs_tol": abs_tol, "rel_tol": 0.0, "H_min": 1e-5},
    )
    sim.initialize(0.0, 2.0)
    sim.run()
    sim.terminate()
    return sim.records


def test_hold_error_shortens_the_steps_as_the_square_root_of_the_tolerance(test_fmus):
    """``error = "hold"``: every accepted step's estimate is ≤ 1, the steps stay on the grid t₀ + k·H (an H step
    never straddles a grid point), and since the chord's miss scales as H²|u''|, a 100× tighter tolerance shortens
    the steps by about 100^{1/2} = 10 (within the controller's quantisation: safety 0.9, doubling growth)."""
    mean_H = {}
    for tol in (1e-3, 1e-5):
        records = _hold_error_run(test_fmus, tol)
        assert all(r.error <= 1.0 for r in records)
        assert sum(r.rejected for r in records) >= 1
        ends = np.array([r.t for r in records])
        grid = np.arange(0.05, 2.0 + 1e-9, 0.05)
        assert np.all(np.min(np.abs(ends[:, None] - grid[None, :]), axis=0) < 1e-9)  # every grid point is a step end
        mean_H[tol] = 2.0 / len(records)
    ratio = mean_H[1e-3] / mean_H[1e-5]
    assert 5 < ratio < 20


def test_hold_error_of_a_parabola():
    """The estimate against the exact chord miss: u = t²/2 (u'' = 1) over H = 1 after a step of 2: the chord misses
    the parabola by H²/8 at mid-step; the extrapolated line misses u(tₙ₊₁) by H(H + H_prev)/2; ZOH by the step."""
    c = StepController(StepConfig(H=1.0, abs_tol=1.0, rel_tol=0.0), order=2)
    u = lambda t: np.array([0.5 * t**2])
    args = (u(3.0), u(2.0), u(0.0), 1.0, 2.0)
    assert c.hold_error(*args, "interpolate") == pytest.approx(1 / 8)
    assert c.hold_error(*args, "extrapolate") == pytest.approx(1.0 * 3.0 / 2)
    assert c.hold_error(*args, "zoh") == pytest.approx(2.5)
    with pytest.raises(ConfigError, match="applies to fixed steps"):
        StepConfig(H=1.0, mode="adaptive", error="hold")
