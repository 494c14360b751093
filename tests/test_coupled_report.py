"""``rebcosim report DIR`` (master/report.py, models/tape_report.py) on a short oscillator run (fast) and on the
coupled tape run (slow: the figures of the REBCO case)."""

import numpy as np
import pytest

from rebcosim.master.cli import main
from rebcosim.master.recorder import read_results
from rebcosim.master.scenario import SCENARIO_DIR
from rebcosim.models import tape_report


@pytest.fixture(scope="module")
def oscillator_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("osc")
    assert (
        main(
            ["run", str(SCENARIO_DIR / "oscillator.toml"), "--set", "experiment.stop=0.2", "--out", str(out), "--quiet"]
        )
        == 0
    )
    return out


def test_report_of_a_generic_run_lists_every_figure(oscillator_run):
    assert main(["report", str(oscillator_run)]) == 0
    page = (oscillator_run / "report" / "report.md").read_text()
    for name in ("timeseries_s1.png", "timeseries_s2.png", "iterations.png", "energy_residual.png"):
        assert (oscillator_run / "report" / name).stat().st_size > 1000
        assert f"({name})" in page
    assert "200 accepted macro-steps" in page  # 0.2 s / 1 ms (scenarios/oscillator.toml step)


def test_tape_figures_skip_a_run_that_is_not_a_tape(oscillator_run, tmp_path):
    assert tape_report.tape_units(read_results(oscillator_run / "results.h5")) is None
    assert tape_report.figures(read_results(oscillator_run / "results.h5"), tmp_path) == []


def test_report_of_a_missing_run_is_one_error(tmp_path, capsys):
    assert main(["report", str(tmp_path / "nothing")]) == 1
    assert "no results.h5" in capsys.readouterr().err


def test_energy_balance_of_a_consistent_record_is_zero():
    # W = U + D exactly (made-up but consistent energies [J]): the mismatch is 0; a 1 % surplus of W reads 1 %
    t = np.linspace(0.0, 1.0, 5)
    u, d = 1e-4 * t, 2e-5 * t**2
    outputs = {f"peec.{k}": np.zeros(5) for k in ("B", "torque")}
    outputs.update({f"peec.{k}": np.zeros((5, 6)) for k in ("I", "Fx", "Fy", "Fz")})
    outputs.update({f"sph.{k}": np.zeros((5, 6)) for k in ("theta", "ux", "uy", "uz")})
    outputs.update({"sph.strain_energy": u, "sph.plastic_dissipation": d, "sph.external_work": u + d})
    results = {"time": t, "outputs": outputs, "scenario": {}}
    np.testing.assert_allclose(tape_report.energy_balance(results)["mismatch"], 0.0, atol=1e-15)
    outputs["sph.external_work"] = 1.01 * (u + d)
    assert tape_report.energy_balance(results)["mismatch"][-1] == pytest.approx(0.01 / 1.01, rel=1e-12)
