"""The coupled REBCO scenario end to end (scenarios/quick.toml: the seed case at the CI resolutions, Gauss–Seidel
PEEC → shell with the kmag spring, iterated with IQN-ILS): PEEC FMU ↔ shell FMU through the master.

Physical and numerical facts checked (docs/theory/peec.md §7.4; docs/design.md §1):

- during the ramp-up the screening currents' torque is positive and turns the tape toward the field: θ at
  mid-span grows from 0 toward the field angle α;
- the torque reverses on the downramp, later than the estimate of docs/theory/peec.md §7.4 for a tape held still;
- the cycle ends with a residual twist and plastic strain, and the plastic strain appears first next to the clips;
- energy: the work of the Lorentz forces on the tape equals its strain energy plus plastic dissipation within 2 %;
- every macro-step converged to the scenario's coupling tolerance, with the iterations logged;
- halving the macro-step changes mid-span θ(t) by less than the accuracy the scenario states (0.1°), and a
  converged Jacobi-iterated run agrees with the Gauss–Seidel one within it;
- the same scenario twice gives identical results; a resumed run equals an uninterrupted one.

All slow: the module's fixture runs the whole cycle once (≈ 1 min warm on the 2-core machine).
"""

from pathlib import Path

import numpy as np
import pytest

from rebcosim.fmus import tape_report
from rebcosim.master.checkpoint import checkpoints
from rebcosim.master.progress import ProgressBar
from rebcosim.master.recorder import read_results
from rebcosim.master.runner import resume_run, run_scenario
from rebcosim.master.scenario import SCENARIO_DIR, load_scenario

QUICK = SCENARIO_DIR / "quick.toml"
NW, NL = 10, 45  # scenarios/quick.toml grid
CLIP_CELLS = 10  # 10 mm clips (TapeGeometry default) over 1 mm cells: columns 0–9 and 35–44 are clipped
THETA_ACCURACY = np.deg2rad(0.1)  # the accuracy scenarios/quick.toml states for mid-span θ(t) [rad]
# every test is slow; CI runs those marked `ci` (the Jacobi cross-check and the determinism check are the two
# longest and stay in the full slow suite: CI keeps under 30 minutes)
pytestmark = pytest.mark.slow


def _mid_theta(results: dict) -> np.ndarray:
    """Mean θ over the width of the mid-span column of cells [rad] at every recorded time."""
    theta = results["outputs"]["sph.theta"]
    return theta.reshape(len(results["time"]), NL, NW)[:, NL // 2, :].mean(axis=1)


def _run(out: Path, overrides=()) -> dict:
    run_scenario(load_scenario(QUICK, list(overrides)), out_dir=out, quiet=True)
    results = read_results(out / "results.h5")
    results["dir"] = out
    return results


def _at(results: dict, times) -> np.ndarray:
    """Mid-span θ at the given times (which must be communication points of the run) [rad]."""
    index = [int(np.argmin(np.abs(results["time"] - t))) for t in times]
    assert np.allclose(results["time"][index], times, atol=1e-9)
    return _mid_theta(results)[index]


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory) -> dict:
    return _run(tmp_path_factory.mktemp("quick"))


@pytest.mark.ci
def test_ramp_up_turns_the_tape_toward_the_field(quick_run):
    time, out = quick_run["time"], quick_run["outputs"]
    field = out["peec.B"]
    alpha = np.deg2rad(18.0)  # scenarios/quick.toml field_angle
    rising = (np.diff(field, prepend=0.0) > 0) & (time > 0)
    theta = _mid_theta(quick_run)
    # positive torque while the field rises (docs/theory/peec.md §7.4: diamagnetic moment, torque toward the field)
    assert np.all(out["peec.torque"][rising] > 0)
    # θ turns toward α monotonically and settles there: measured 17.92° at the 1 T peak. The screening currents'
    # torque falls to zero near θ = α; their hysteresis lets the tape pass α slightly (18.09° at 2 T in the 5 T
    # cycle of paper.toml at the same resolution), so the bound is α + 5 %, not α
    assert np.all(np.diff(theta[rising]) > 0)
    assert np.max(theta[rising]) < 1.05 * alpha
    assert theta[rising][-1] > 0.9 * alpha


@pytest.mark.ci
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
    # docs/theory/peec.md §7.4: for a tape held still the moment reverses ≈ ln3·B_d/sin α ≈ 0.32 T below the peak. The
    # coupled tape unwinds as the field falls (θ decreases, α − θ grows), which slows the fall of the field
    # it screens, B⊥ = B sin(α − θ): the reversal comes later (measured 0.56 T below the 1 T peak). Asserted:
    # later than the held-still estimate, and before the field is back to zero.
    assert 0.32 <= drop < field[peak]


@pytest.mark.ci
def test_every_step_converged_and_iterations_are_logged(quick_run):
    steps = quick_run["steps"]
    scheme = quick_run["scenario"]["scheme"]
    assert np.all(steps["rejected"] == 0)
    assert np.all((steps["iterations"] >= 2) & (steps["iterations"] <= scheme["max_iterations"]))
    assert np.all(steps["residual"] <= 1.0)  # the WRMS norm of the θ residual, scaled by abs + rel·|θ|: ≤ 1 converged
    log = (Path(quick_run["dir"]) / "iterations.log").read_text().splitlines()
    rows = [line.split() for line in log if not line.startswith("#")][1:]  # the header line, then one per step
    assert [int(row[3]) for row in rows] == steps["iterations"].astype(int).tolist()


@pytest.mark.ci
def test_the_cycle_ends_with_plastic_strain_and_a_residual_twist(quick_run):
    out = quick_run["outputs"]
    # at B = 0 the Lorentz forces vanish, so an elastic tape would be back at θ = 0 to the shell's tolerance
    # (rtol 1e-6: ~1e-6 rad); the plastic strain left next to the clips keeps it twisted (measured 4.1e-3 rad
    # = 0.24° at mid-span; asserted > 1e-3 rad)
    assert abs(out["peec.torque"][-1]) < 1e-6 * np.abs(out["peec.torque"]).max()
    assert out["sph.plastic_fraction"][-1] > 0.0
    assert out["sph.max_plastic_strain"][-1] > 0.0
    assert _mid_theta(quick_run)[-1] > 1e-3


@pytest.mark.ci
def test_plastic_strain_appears_first_next_to_the_clips(quick_run):
    # docs/design.md §1 and the seed: the twist is largest in bending where the clips stop it, so the tape yields there
    # first. Measured: first plastic cells at 36 s in columns 10 and 34, the free columns touching the clips.
    strain = quick_run["outputs"]["sph.plastic_strain"].reshape(len(quick_run["time"]), NL, NW).max(axis=2)
    first = int(np.argmax(strain.max(axis=1) > 0))
    assert first > 0, "no plastic strain anywhere in the cycle"
    columns = np.flatnonzero(strain[first] > 0)
    distance = np.minimum(np.abs(columns - (CLIP_CELLS - 1)), np.abs(columns - (NL - CLIP_CELLS)))
    assert np.all(distance <= 1), columns  # within one cell (1 mm) of a clip end
    # and the clipped columns themselves stay elastic (position and director fixed: no strain increment)
    assert not np.any(strain[:, : CLIP_CELLS - 1] > 0) and not np.any(strain[:, NL - CLIP_CELLS + 1 :] > 0)


@pytest.mark.ci
def test_work_of_the_lorentz_forces_is_strain_energy_plus_dissipation(quick_run):
    balance = tape_report.energy_balance(quick_run)
    assert balance is not None
    # issue 8: W (the Lorentz forces' work on the shell, incl. the kmag spring, which exerts nothing at the
    # converged θ_ref = θ) = U + D_p within 2 %; mismatch = (W − U − D_p)/max|W| (fmus/tape_report.py).
    # Measured 0.0025 % at most (the increment work is Simpson's rule on the rotating path).
    assert np.all(np.abs(balance["mismatch"]) < 0.02), balance["mismatch"]


@pytest.mark.ci
def test_halving_the_macro_step_changes_theta_by_less_than_the_stated_accuracy(quick_run, tmp_path):
    fine = _run(tmp_path / "half", ["experiment.step=3 s"])
    times = quick_run["time"]
    # measured 0.034° (at 48 s) against the stated 0.1°
    assert np.max(np.abs(_at(fine, times) - _mid_theta(quick_run))) < THETA_ACCURACY


TWO_12_S_STEPS = ("experiment.step=12 s", "experiment.step_control.H_start=12 s")


def test_a_converged_jacobi_run_agrees_with_gauss_seidel(tmp_path):
    # Jacobi's residual is the WRMS over every coupled value — forces, the N·nw spring blocks, kmag, θ_ref and θ:
    # 9 450 values of which θ is 450 — so at the same tolerance its θ residual is diluted about 20×; the claim is
    # the fixed point, so the Jacobi run iterates to a 10× tighter tolerance (two steps: Jacobi needs 2–3× the
    # evaluations of Gauss–Seidel, so the check stops at 24 s). Measured at quick.toml's own tolerance: 0.121° at
    # 24 s, the dilution at work.
    jacobi = _run(
        tmp_path / "jacobi",
        [
            "scheme.kind=jacobi",
            "experiment.stop=24 s",
            "scheme.convergence.abs_tol=1e-5",
            "scheme.convergence.rel_tol=1e-4",
            "scheme.max_iterations=30",
            # quick.toml's first IQN update, a plain pass (ω = 1), relies on the Gauss–Seidel pass contracting with
            # the block spring (docs/coupling-stability.md §3.1); a Jacobi pass is another map: it starts at ω = 0.5,
            # and from t = 0 with two 12 s steps, because from quick.toml's 1.5 s first step the Jacobi iteration
            # does not converge (measured: residual 5.55, then 69, 128, 69, 128, … for 30 evaluations, with ω = 1
            # and 0.5 alike; open, docs/coupling-stability.md §3.2)
            "scheme.acceleration.initial_relaxation=0.5",
            *TWO_12_S_STEPS,
        ],
    )
    # Gauss–Seidel with the same steps (12 and 24 s), so that only the scheme differs
    gauss_seidel = _run(tmp_path / "gs", ["experiment.stop=24 s", *TWO_12_S_STEPS])
    # the same fixed point per step up to the coupling tolerance, inside 0.1°
    times = jacobi["time"]
    assert np.max(np.abs(_mid_theta(jacobi) - _at(gauss_seidel, times))) < THETA_ACCURACY


def test_same_scenario_twice_is_identical(tmp_path):
    # two macro-steps are enough to see any nondeterminism (threading, uninitialised state, cache order)
    runs = [_run(tmp_path / name, ["experiment.stop=24 s"]) for name in ("a", "b")]
    for key in ("sph.theta", "sph.plastic_strain", "peec.Fz", "peec.I", "peec.kmag"):
        np.testing.assert_array_equal(runs[0]["outputs"][key], runs[1]["outputs"][key])
    np.testing.assert_array_equal(runs[0]["steps"]["iterations"], runs[1]["steps"]["iterations"])


@pytest.mark.ci
def test_a_resumed_run_equals_the_uninterrupted_one(quick_run, tmp_path, monkeypatch):
    short = ["experiment.stop=36 s", "output.checkpoint_every=2"]
    # the uninterrupted run: the first 36 s of the whole cycle (same code, same process: compared bit for bit; a
    # step ends at 36 s in both, so the stop time changes no step before it)
    upto = quick_run["time"] <= 36.0 + 1e-9
    reference = {"outputs": {k: v[upto] for k, v in quick_run["outputs"].items()}}
    reference["steps"] = {"iterations": quick_run["steps"]["iterations"][: int(upto.sum()) - 1]}
    original = ProgressBar.on_step

    def interrupt(self, sim, record):  # Ctrl-C after step 3: the newest checkpoint is the one of step 2
        original(self, sim, record)
        if sim.step_index == 3:
            raise KeyboardInterrupt

    monkeypatch.setattr(ProgressBar, "on_step", interrupt)
    with pytest.raises(KeyboardInterrupt):
        run_scenario(load_scenario(QUICK, short), out_dir=tmp_path / "cut", quiet=True)
    monkeypatch.setattr(ProgressBar, "on_step", original)
    assert [p.name for p in checkpoints(tmp_path / "cut")] == ["step_000000002.ckpt"]
    resume_run(tmp_path / "cut", quiet=True)
    resumed = read_results(tmp_path / "cut" / "results.h5")
    assert resumed["time"].tolist() == pytest.approx([0, 1.5, 3, 6, 12, 18, 24, 30, 36])  # H_start 1.5 s, then 6 s
    # bit-identical: the IQN-ILS columns reused from past steps, the units' states (plastic strain, currents)
    # and the recorder all come back from the checkpoint of step 2
    for key in ("sph.theta", "sph.plastic_strain", "peec.I", "peec.Fz", "peec.kmag"):
        np.testing.assert_array_equal(resumed["outputs"][key], reference["outputs"][key], err_msg=key)
    np.testing.assert_array_equal(resumed["steps"]["iterations"], reference["steps"]["iterations"])
