"""scenarios/paper.toml at the CI resolutions past 4 T, where the former per-cell springs stopped converging
(docs/seed-comparison.md, "The 4 T wall"; docs/coupling-stability.md §3.1). Checked on the ramp to 4.4 T (264 s):

- every macro-step converged at the full H = 6 s, none retried, within the scenario's max_iterations;
- the torque is positive while the field rises, and mid-span θ stays at the field angle once aligned;
- the loads' work on the shell equals its strain energy plus plastic dissipation within 2 %.

Slow (≈ 1 min warm on the 2-core machine).
"""

import numpy as np
import pytest

from rebcosim.fmus import tape_report
from rebcosim.master.recorder import read_results
from rebcosim.master.runner import run_scenario
from rebcosim.master.scenario import SCENARIO_DIR, load_scenario

CI_RESOLUTIONS = ["units.peec.grid=10x45", "units.sph.grid=10x45", "units.sph.parameters.dx=250 um"]
NW, NL = 10, 45
pytestmark = [pytest.mark.slow, pytest.mark.ci]


@pytest.fixture(scope="module")
def paper_to_4_4_T(tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("paper")
    resolved = load_scenario(SCENARIO_DIR / "paper.toml", [*CI_RESOLUTIONS, "experiment.stop=264"])
    run_scenario(resolved, out_dir=out, quiet=True)
    results = read_results(out / "results.h5")
    results["max_iterations"] = resolved.model.scheme.max_iterations
    return results


def test_every_step_past_4_T_converges_at_the_full_macro_step(paper_to_4_4_T):
    steps = paper_to_4_4_T["steps"]
    assert steps["t"][-1] == pytest.approx(264.0)  # 4.4 T at 1 T/min: past the step 4.0 → 4.2 T that stopped
    # scenarios/paper.toml: the start steps ending at 1.5, 3 and 6 s (H_start), then experiment.step; a cut
    # would show as a shorter step
    assert np.allclose(steps["H"], [1.5, 1.5, 3.0] + [6.0] * (len(steps["H"]) - 3))
    assert np.all(steps["rejected"] == 0)
    assert np.all(steps["iterations"] <= paper_to_4_4_T["max_iterations"])


def test_ramp_up_torque_positive_and_mid_span_aligned_with_the_field(paper_to_4_4_T):
    time, out = paper_to_4_4_T["time"], paper_to_4_4_T["outputs"]
    assert np.all(out["peec.torque"][time > 0] > 0)  # diamagnetic screening currents turn the tape to the field
    theta = out["sph.theta"].reshape(len(time), NL, NW)[:, NL // 2, :].mean(axis=1)
    alpha = np.deg2rad(18.0)  # scenarios/paper.toml field_angle
    # aligned from 1 T on: 0.1° = the accuracy paper.toml states for mid-span θ(t), plus the 0.11° by which the
    # hysteretic tape passes α on the ramp (18.106° at 96 s in a run at a 100× tighter coupling tolerance, 1e-6 rad +
    # 1e-5; this scenario's own tolerance puts it 0.093° higher there, 18.19° at 84 s)
    assert np.all(np.abs(theta[time >= 60] - alpha) < np.deg2rad(0.1 + 0.11))


def test_work_of_the_loads_is_strain_energy_plus_dissipation(paper_to_4_4_T):
    balance = tape_report.energy_balance(paper_to_4_4_T)
    assert np.max(np.abs(balance["mismatch"])) < 0.02  # issue 8's 2 %; measured 0.04 % over the whole cycle
