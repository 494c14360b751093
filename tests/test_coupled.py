"""The coupled REBCO scenario end to end (scenarios/quick_kmag.toml: quick.toml's case with the kmag-linearised
interface, one evaluation per step; the iterated quick.toml does not finish in reasonable time yet): PEEC FMU ↔
shell FMU through the master.

Physical facts checked (em_peec.md §7; DESIGN.md §1):

- during the ramp-up the screening currents' torque is positive and turns the tape toward the field: θ at
  mid-span grows from 0 toward the field angle α;
- the torque reverses on the downramp, later than em_peec.md §7's estimate for a tape held still (ln 3·B_d/sin α
  ≈ 0.32 T below the peak), because the tape unwinds as the field falls;
- every macro-step is accepted with the scheme's evaluation count (one, without iteration), and logged;
- the same scenario run twice gives bit-identical results (deterministic units, fresh FMU states).

All slow: one quick run costs minutes on the 2-core machine. The module's fixture runs it once.
"""

from pathlib import Path

import numpy as np
import pytest

from rebcosim.master.recorder import read_results
from rebcosim.master.runner import run_scenario
from rebcosim.master.scenario import SCENARIO_DIR, load_scenario

QUICK = SCENARIO_DIR / "quick_kmag.toml"  # the iterated quick.toml does not finish yet (scenario header)
pytestmark = [pytest.mark.slow, pytest.mark.ci]  # ~20 s warm: the end-to-end check CI runs


def _mid_theta(results: dict, nw: int = 10, nl: int = 45) -> np.ndarray:
    """Mean θ over the width of the mid-span column of cells [rad] at every recorded time."""
    theta = results["outputs"]["sph.theta"]
    return theta.reshape(len(results["time"]), nl, nw)[:, nl // 2, :].mean(axis=1)


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("quick")
    run_scenario(load_scenario(QUICK), out_dir=out, quiet=True)
    results = read_results(Path(out) / "results.h5")
    results["dir"] = out
    return results


def test_ramp_up_turns_the_tape_toward_the_field(quick_run):
    time, out = quick_run["time"], quick_run["outputs"]
    field = out["peec.B"]
    alpha = np.deg2rad(18.0)  # scenarios/quick.toml field_angle
    rising = (np.diff(field, prepend=0.0) > 0) & (time > 0)
    theta = _mid_theta(quick_run)
    # positive torque while the field rises (em_peec.md §7: diamagnetic moment, torque toward the field)
    assert np.all(out["peec.torque"][rising] > 0)
    # θ turns toward α: positive, and it does not overshoot α by more than the step-to-step wobble of
    # the converged scheme (10 % of α: the tolerance of the coupling, 1e-3 relative, is far tighter)
    assert np.all(theta[rising] > 0)
    assert np.max(theta[rising]) < 1.1 * alpha
    assert theta[rising][-1] > 0.5 * alpha


def test_torque_reverses_on_the_downramp_later_than_for_a_tape_held_still(quick_run):
    out, time = quick_run["outputs"], quick_run["time"]
    field, torque = out["peec.B"], out["peec.torque"]
    peak = int(np.argmax(field))
    after = np.nonzero((np.arange(len(time)) > peak) & (torque < 0))[0]
    assert after.size > 0, "the torque never reversed after the field peak"
    i = after[0]
    # the field where the torque crosses zero, linear between the two samples around the sign change
    b_zero = field[i - 1] + (field[i] - field[i - 1]) * torque[i - 1] / (torque[i - 1] - torque[i])
    drop = field[peak] - b_zero
    # em_peec.md §7: for a tape held still the moment reverses ≈ ln3·B_d/sin α ≈ 0.32 T below the peak. The
    # coupled tape unwinds as the field falls (θ decreases, α − θ grows), which slows the fall of the field
    # it screens, B⊥ = B sin(α − θ): the reversal comes later. Measured on quick_kmag.toml: 0.49 T below the
    # 1 T peak. Asserted: later than the held-still estimate, and before the field is back to zero.
    assert 0.32 <= drop < field[peak]


def test_every_step_converged_and_iterations_are_logged(quick_run):
    steps = quick_run["steps"]
    scheme = quick_run["scenario"]["scheme"]
    assert np.all(steps["iterations"] >= 1)
    if scheme["iteration"] == "none":  # one evaluation of each unit per step (the kmag-linearised interface)
        assert np.all(steps["iterations"] == 1)
    else:
        assert np.all(steps["iterations"] <= scheme["max_iterations"])
    log = (Path(quick_run["dir"]) / "iterations.log").read_text().splitlines()
    assert len([line for line in log if not line.startswith("#")]) == len(steps["t"]) + 1  # header + one per step


def test_same_scenario_twice_is_identical(quick_run, tmp_path):
    # two macro-steps are enough to see any nondeterminism (threading, uninitialised state, cache order)
    resolved = load_scenario(QUICK, ["experiment.stop=24"])
    runs = []
    for name in ("a", "b"):
        run_scenario(resolved, out_dir=tmp_path / name, quiet=True)
        runs.append(read_results(tmp_path / name / "results.h5"))
    for key in ("sph.theta", "peec.Fz", "peec.I"):
        np.testing.assert_array_equal(runs[0]["outputs"][key], runs[1]["outputs"][key])


def test_the_cycle_ends_with_plastic_strain_and_a_residual_twist(quick_run):
    out = quick_run["outputs"]
    # at B = 0 the Lorentz forces vanish (PEEC torque −2e-9 N·m at the end), so an elastic tape would be back at
    # θ = 0 to the shell's tolerance (rtol 1e-6: ~1e-6 rad); the plastic strain left next to the clips keeps it
    # twisted (measured 4.7e-3 rad = 0.27° at mid-span; asserted > 1e-3 rad)
    assert abs(out["peec.torque"][-1]) < 1e-6 * np.abs(out["peec.torque"]).max()
    assert out["sph.plastic_fraction"][-1] > 0.0
    assert out["sph.max_plastic_strain"][-1] > 0.0
    assert _mid_theta(quick_run)[-1] > 1e-3
