"""The master as an FMI 2.0 co-simulation host, tried with the native Probe FMU (tests/master/native/probe_fmu.c,
built by the ``probe_fmu`` fixture of conftest.py): the FMI state machine on failures, an FMU that ends the run,
the unit's log, bad binaries, every variable type, and start values against the model description."""

import tempfile
from pathlib import Path

import pytest

from rebcosim.master.cli import EXIT_FAILED, EXIT_OK, EXIT_USAGE, main
from rebcosim.master.config import SchemeConfig, StepConfig
from rebcosim.master.cosim import CoSimulation
from rebcosim.master.errors import UnitError
from rebcosim.master.units import Unit


def scenario(path: Path, units: dict[str, tuple[Path, dict]], connections=(), stop=1.0, step=0.1, extra="") -> Path:
    """Write a scenario of Probe units: ``units`` maps a unit name to (FMU path, parameters)."""
    lines = [f'name = "{path.stem}"', f"connections = {list(connections)!r}".replace("'", '"')]
    lines += ["[experiment]", f"stop = {stop!r}", f"step = {step!r}", "[output]", "progress = false"]
    for name, (fmu, parameters) in units.items():
        lines += [f"[units.{name}]", f'fmu = "{fmu}"', f"[units.{name}.parameters]"]
        lines += [f"{key} = {value!r}".replace("'", '"') for key, value in parameters.items()]
    path.write_text("\n".join(lines) + "\n" + extra, encoding="utf-8")
    return path


@pytest.fixture
def traced(tmp_path, monkeypatch):
    """The Probe's call trace (instantiate / terminate / free, one line each) and an empty extraction folder."""
    trace = tmp_path / "trace.txt"
    monkeypatch.setenv("PROBE_TRACE", str(trace))
    extraction = tmp_path / "tmp"
    extraction.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(extraction))  # where fmpy extracts the FMUs

    def calls() -> list[str]:
        return trace.read_text().splitlines() if trace.is_file() else []

    calls.extraction = extraction
    return calls


# -- item 2: the real error, and the FMI state machine on every failure path ------------------------------------
def test_a_wrong_guid_reports_the_instantiation_not_the_clean_up(probe_fmu, tmp_path, traced, capsys):
    good, bad = probe_fmu("Good"), probe_fmu("Bad", guid="{someone-else}")
    path = scenario(tmp_path / "guid.toml", {"a": (good, {}), "b": (bad, {})})
    assert main(["run", str(path), "--quiet", "--out", str(tmp_path / "run")]) == EXIT_FAILED
    err = capsys.readouterr().err
    assert "unit 'b': fmi2Instantiate returned NULL" in err, err
    assert "wrong GUID {someone-else}" in err, err  # what the unit said
    assert "fmi2Terminate" not in err, err
    # a was instantiated but never initialised: freed, not terminated; b's NULL handle is never freed
    assert traced() == ["instantiate a", "free a"]
    assert list(traced.extraction.iterdir()) == []  # both extracted folders removed


def test_a_failed_initialisation_frees_without_terminate(probe_fmu, tmp_path, traced, capsys):
    path = scenario(tmp_path / "init.toml", {"p": (probe_fmu(), {"fail_init": 1})})
    assert main(["run", str(path), "--quiet", "--out", str(tmp_path / "run")]) == EXIT_FAILED
    err = capsys.readouterr().err
    assert "unit 'p': fmi2ExitInitializationMode returned fmi2Error (3)" in err, err
    assert "Illegal call sequence" not in err and "fmi2Terminate" not in err, err
    assert traced() == ["instantiate p", "free p"]
    assert list(traced.extraction.iterdir()) == []


def test_a_refused_start_value_is_the_error_reported(probe_fmu, traced):
    """An illegal enumeration value set before initialisation: the fmi2SetInteger failure is the error raised,
    and the clean-up afterwards (free, no fmi2Terminate) raises nothing."""
    sim = CoSimulation({"p": Unit("p", probe_fmu(), {"mode_in": 7})}, [], SchemeConfig(), StepConfig(H=0.1))
    with pytest.raises(UnitError, match=r"unit 'p': fmi2SetInteger\(mode_in\) returned fmi2Error") as info:
        sim.initialize(0.0, 1.0)
    assert "not a value of the enumeration Mode" in str(info.value)
    sim.terminate()
    assert traced() == ["instantiate p", "free p"]
    assert list(traced.extraction.iterdir()) == []


def test_a_completed_run_terminates_and_frees_every_instance(probe_fmu, tmp_path, traced):
    path = scenario(tmp_path / "ok.toml", {"a": (probe_fmu(), {}), "b": (probe_fmu(), {})})
    assert main(["run", str(path), "--quiet", "--out", str(tmp_path / "run")]) == EXIT_OK
    assert traced() == ["instantiate a", "instantiate b", "terminate a", "free a", "terminate b", "free b"]
    assert list(traced.extraction.iterdir()) == []


# -- item 1: an FMU that ends the simulation --------------------------------------------------------------------
def test_an_fmu_that_ends_the_run_ends_it_cleanly_as_fmpy_does(probe_fmu, tmp_path, capsys):
    """t_end = 0.55 s of a 1 s run with H = 0.1 s: the step [0.5, 0.6] ends at 0.55 s with fmi2Terminated. The run
    exits 0 naming the unit and the time, and its rows equal fmpy.simulate_fmu's bit for bit (fmpy records the
    last row at fmi2LastSuccessfulTime)."""
    from fmpy import simulate_fmu

    from rebcosim.master.recorder import read_results

    fmu = probe_fmu()
    ref = simulate_fmu(str(fmu), stop_time=1.0, output_interval=0.1, start_values={"t_end": 0.55}, output=["x", "y"])
    path = scenario(tmp_path / "ends.toml", {"p": (fmu, {"t_end": 0.55})})
    assert main(["run", str(path), "--quiet", "--out", str(tmp_path / "run")]) == EXIT_OK
    err = capsys.readouterr().err
    assert "unit 'p' ended the simulation at t = 0.55 s" in err, err
    assert "the model ends at t_end = 0.55 s" in err, err  # what the unit said
    results = read_results(tmp_path / "run" / "results.h5")
    assert results["time"].tolist() == ref["time"].tolist()  # 0, 0.1, …, 0.5, 0.55: 7 rows
    assert len(ref) == 7
    assert results["outputs"]["p.x"].tolist() == ref["x"].tolist()


def test_a_unit_that_ends_inside_a_coupled_step_ends_the_run_at_its_time(probe_fmu, tmp_path, capsys):
    """Two units, Gauss–Seidel with step cuts allowed (so the step can be rolled back): a ends at 0.55 s inside
    [0.5, 0.6]; the step is taken again from 0.5 up to 0.55 s, so every unit's last row is at that time."""
    from rebcosim.master.recorder import read_results

    units = {"a": (probe_fmu(), {"t_end": 0.55}), "b": (probe_fmu(), {})}
    extra = '[scheme]\nkind = "gauss_seidel"\n[experiment.step_control]\nH_min = 0.001\n'
    path = scenario(tmp_path / "ends2.toml", units, ["a.x -> b.u"], extra=extra)
    assert main(["run", str(path), "--quiet", "--out", str(tmp_path / "run")]) == EXIT_OK
    assert "unit 'a' ended the simulation at t = 0.55 s" in capsys.readouterr().err
    results = read_results(tmp_path / "run" / "results.h5")
    assert results["time"][-1] == 0.55 and len(results["time"]) == 7
    assert results["outputs"]["b.x"][-1] == 0.55  # b stepped to a's end, not to 0.6
    # Gauss–Seidel a → b: b's input is a.x after a's step, 0.55, and b's y = u + 1
    assert results["outputs"]["b.y"][-1] == 0.55 + 1


# -- item 7: the unit's own words -------------------------------------------------------------------------------
def test_a_failed_initialisation_says_why_and_the_whole_log_is_kept(probe_fmu, tmp_path, capsys):
    path = scenario(tmp_path / "init.toml", {"p": (probe_fmu(), {"fail_init": 1})})
    assert main(["run", str(path), "--quiet", "--out", str(tmp_path / "run")]) == EXIT_FAILED
    err = capsys.readouterr().err
    assert "fmi2ExitInitializationMode returned fmi2Error (3): the unit said: fail_init = 1: the probe refuses" in err
    log = (tmp_path / "run" / "units" / "p.log").read_text().splitlines()
    assert log[0] == "# unit 'p' (Probe.fmu); log categories declared: logStatusError, logStatusWarning, logEvents"
    assert log[1:] == ["error [logStatusError] fail_init = 1: the probe refuses to initialise"]


def test_every_category_is_logged_to_the_run_folder(probe_fmu, tmp_path):
    """Debug logging on: the Probe's logEvents messages (one per step, sent only with logging on) and its warning
    reach units/p.log with their categories; ten steps of 0.1 s."""
    path = scenario(tmp_path / "log.toml", {"p": (probe_fmu(), {"fail_init": 2})})
    assert main(["run", str(path), "--quiet", "--out", str(tmp_path / "run")]) == EXIT_OK
    log = (tmp_path / "run" / "units" / "p.log").read_text().splitlines()
    assert log[1] == "warning [logStatusWarning] fail_init = 2: initialised anyway"
    assert log[2] == "ok [logEvents] step 1 to t = 0.1 s"
    assert len(log) == 2 + 10 and log[-1] == "ok [logEvents] step 10 to t = 1 s"


def test_a_discarded_step_shows_the_units_reason(test_fmus, tmp_path):
    """A Python slave (rebcosim's linux64 binary) rejects every step over 10 ms in [0.5, 0.6] s and logs why; with
    H_min = H the run stops at the first cut, and the error carries the unit's words."""
    from rebcosim.master.errors import StepTooSmall

    params = {"m": 2.0, "c": 3.0, "d": 0.1, "x0": 1.0, "v0": 0.3}
    window = {"discard_start": 0.5, "discard_stop": 0.6, "discard_max_step": 0.01}
    unit = Unit("mech", test_fmus["mass"], {**params, **window})
    sim = CoSimulation({"mech": unit}, [], SchemeConfig(), StepConfig(H=0.1, H_min=0.05))
    sim.initialize(0.0, 1.0)
    with pytest.raises(StepTooSmall) as info:
        sim.run()
    sim.terminate()
    assert "the unit said: step of 0.05 s at t = 0.5 s refused: at most discard_max_step = 0.01 s" in str(info.value)


# -- item 5: bad binaries found before anything runs ------------------------------------------------------------
@pytest.mark.parametrize(
    "variant, problem",
    [
        (
            {"binary": None},
            "no model binary binaries/linux64/Probe.so (modelIdentifier 'Probe', FMI 2.0 §2.3); it has "
            "no binaries for linux64",
        ),
        (
            {"identifier": "Prbe"},
            "no model binary binaries/linux64/Prbe.so (modelIdentifier 'Prbe', FMI 2.0 §2.3); "
            "it has binaries/linux64/Probe.so",
        ),
        (
            {"binary": b"MZ not a shared library"},
            "the model binary binaries/linux64/Probe.so is not a shared library (no ELF header; 23 bytes)",
        ),
        ({"binary": "cut"}, "the model binary binaries/linux64/Probe.so is cut short"),
        ({"members": {"/tmp/evil.txt": b"x"}}, "the archive member '/tmp/evil.txt' has an absolute path"),
        (
            {"members": {"resources/../../evil.txt": b"x"}},
            "the archive member 'resources/../../evil.txt' has an absolute path or climbs out of the FMU folder (..)",
        ),
    ],
    ids=["no-binary", "wrong-identifier", "not-elf", "cut-short", "absolute-member", "dot-dot-member"],
)
def test_a_bad_binary_is_a_scenario_error_before_anything_runs(probe_fmu, tmp_path, capsys, variant, problem):
    if variant.get("binary") == "cut":  # the first half of the compiled library
        variant = {"binary": probe_fmu.library.read_bytes()[: probe_fmu.library.stat().st_size // 2]}
    path = scenario(tmp_path / "bad.toml", {"p": (probe_fmu("Bad", **variant), {})})
    assert main(["run", str(path), "--quiet", "--out", str(tmp_path / "run")]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert f"units.p.fmu: Bad.fmu: {problem}" in err, err
    assert not (tmp_path / "run").exists()  # refused before the run folder was made
