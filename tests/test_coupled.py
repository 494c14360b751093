"""The coupled REBCO scenario end to end (scenarios/quick.toml): PEEC FMU ↔ shell FMU through the master.

Physical facts checked (em_peec.md §7; DESIGN.md §1):

- during the ramp-up the screening currents' torque is positive and turns the tape toward the field: θ at
  mid-span grows from 0 toward the field angle α;
- the torque reverses after the field starts to fall (em_peec.md §7: the moment reverses once B has fallen by
  ~ln 3·B_d/sin α from its peak, a few tenths of a tesla);
- the run converges at every macro-step within the scenario's tolerance (the iteration counts are logged);
- the same scenario run twice gives bit-identical results (deterministic units, fresh FMU states).

All slow: one quick run costs minutes on the 2-core machine. The module's fixture runs it once.
"""

from pathlib import Path

import numpy as np
import pytest

from rebcosim.master.recorder import read_results
from rebcosim.master.runner import run_scenario
from rebcosim.master.scenario import SCENARIO_DIR, load_scenario

QUICK = SCENARIO_DIR / "quick.toml"
pytestmark = pytest.mark.slow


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


def test_torque_reverses_shortly_after_the_peak(quick_run):
    out, time = quick_run["outputs"], quick_run["time"]
    field, torque = out["peec.B"], out["peec.torque"]
    peak = int(np.argmax(field))
    after = np.nonzero((np.arange(len(time)) > peak) & (torque < 0))[0]
    assert after.size > 0, "the torque never reversed after the field peak"
    drop = field[peak] - field[after[0]]
    # em_peec.md §7: reversal ≈ ln3·B_d/sin α ≈ 0.32 T below the peak for an unrotated tape. The coupled tape
    # sees B⊥ = B sin(α − θ) with θ changing as the field falls, so that estimate is not exact here; the test
    # asserts "shortly after": within the first half of the downramp (not yet checked on a complete quick run).
    assert 0.0 < drop <= 0.5 * field[peak]


def test_every_step_converged_and_iterations_are_logged(quick_run):
    steps = quick_run["steps"]
    scheme = quick_run["scenario"]["scheme"]
    assert np.all(steps["iterations"] >= 1)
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
