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


# -- item 3: every variable type --------------------------------------------------------------------------------
def test_every_output_type_is_recorded(probe_fmu, tmp_path):
    """Integer, Enumeration, Boolean and String outputs get datasets of their own types; after step k the Probe's
    n = k, mode = 1 + k mod 3, b = k odd, label = "step k" (tests/master/native/probe_fmu.c)."""
    from rebcosim.master.recorder import read_results

    path = scenario(tmp_path / "types.toml", {"p": (probe_fmu(), {})}, stop=0.5)
    assert main(["run", str(path), "--quiet", "--out", str(tmp_path / "run")]) == EXIT_OK
    out = read_results(tmp_path / "run" / "results.h5")["outputs"]
    k = list(range(6))  # row 0 is the initial state
    assert out["p.n"].dtype == "int32" and out["p.n"].tolist() == k
    assert out["p.mode"].tolist() == [1 + i % 3 for i in k]
    assert out["p.b"].dtype == bool and out["p.b"].tolist() == [i % 2 == 1 for i in k]
    assert out["p.label"].tolist() == [f"step {i}" for i in k]
    assert out["p.x"].dtype == "float64"


def test_a_real_to_integer_connection_is_a_scenario_error(probe_fmu, tmp_path, capsys):
    units = {"a": (probe_fmu(), {}), "b": (probe_fmu(), {})}
    path = scenario(tmp_path / "mixed.toml", units, ["a.x -> b.k"])
    assert main(["run", str(path), "--quiet", "--out", str(tmp_path / "run")]) == EXIT_USAGE
    assert "connections[0] = 'a.x -> b.k': type mismatch, a.x is Real but b.k is Integer" in capsys.readouterr().err


def test_matching_non_real_connections_carry_their_values(probe_fmu, tmp_path, capsys):
    """a.n (Integer), a.mode (Enumeration) and a.b (Boolean) feed b's inputs of the same types; Jacobi with ZOH, so
    after the step to t_k b copies a's outputs of t_(k-1): b.k_out = k − 1, b.mode_out = 1 + (k − 1) mod 3,
    b.b_out = (k − 1) odd. A String connection is refused as a scenario error."""
    from rebcosim.master.recorder import read_results

    units = {"a": (probe_fmu(), {}), "b": (probe_fmu(), {})}
    connections = ["a.n -> b.k", "a.mode -> b.mode_in", "a.b -> b.b_in"]
    path = scenario(tmp_path / "typed.toml", units, connections, stop=0.5)
    assert main(["run", str(path), "--quiet", "--out", str(tmp_path / "run")]) == EXIT_OK
    out = read_results(tmp_path / "run" / "results.h5")["outputs"]
    previous = [0, 0, 1, 2, 3, 4]  # a's n at the start of each row's step (row 0: the initial values)
    assert out["b.k_out"].tolist() == previous
    assert out["b.mode_out"].tolist() == [1] + [1 + i % 3 for i in previous[1:]]
    assert out["b.b_out"].tolist() == [False] + [i % 2 == 1 for i in previous[1:]]

    path = scenario(tmp_path / "strings.toml", units, ["a.label -> b.s_in"])
    assert main(["run", str(path), "--quiet", "--out", str(tmp_path / "run2")]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert "a.label is String; connections carry Real, Integer, Enumeration, Boolean variables" in err, err


# -- item 4: every recorded value at its row's time -------------------------------------------------------------
@pytest.mark.parametrize("kind", ["jacobi", "gauss_seidel"])
def test_a_feedthrough_output_that_feeds_nothing_is_recorded_at_its_rows_time(io_fmus, tmp_path, kind):
    """The IO sink's F = k (θ − x) depends directly on its input θ (fed by the source) and feeds nothing. With
    read_order = inputs_first its recorded F must be that of θ and x at the row's time: k (θ_row − x_row) from the
    same row's recorded θ and x, exactly (the same doubles, the same arithmetic: k = 2 is exact). Jacobi steps the
    sink with the previous θ; Gauss–Seidel (source first) already gives it the new one and is the control."""
    from rebcosim.master.recorder import read_results

    units = {"src": (io_fmus["source"], {}), "snk": (io_fmus["sink"], {})}
    extra = f'[scheme]\nkind = "{kind}"\nread_order = "inputs_first"\n'
    path = scenario(tmp_path / "sink.toml", units, ["src.theta[*] -> snk.theta[*]"], stop=0.5, extra=extra)
    assert main(["run", str(path), "--quiet", "--out", str(tmp_path / "run")]) == EXIT_OK
    out = read_results(tmp_path / "run" / "results.h5")["outputs"]
    theta, x, F = out["src.theta"], out["snk.x"], out["snk.F"]
    assert theta.shape == F.shape == (6, 4)
    assert (F == 2.0 * (theta - x)).all(), F - 2.0 * (theta - x)


# -- item 6: values checked against the model description -------------------------------------------------------
@pytest.mark.parametrize(
    "parameters, problem",
    [
        ({"g": 250.0}, "units.p.parameters.g = 250.0: outside the range [0, 100] m/s2 the FMU declares for it"),
        ({"fail_init": 5}, "units.p.parameters.fail_init = 5: outside the range [0, 2] the FMU declares for it"),
        (
            {"mode_in": 7},
            "units.p.parameters.mode_in = 7: not a value of the enumeration Mode (1 (off), 2 (slow), 3 (fast))",
        ),
        (
            {"g": "9.81 m"},
            "units.p.parameters.g = '9.81 m': the FMU declares 'g' in m/s2 (m·s^-2 by its "
            "UnitDefinitions), but '9.81 m' is a length",
        ),
    ],
    ids=["real-above-max", "integer-above-max", "enumeration-item", "wrong-dimension"],
)
def test_a_start_value_is_checked_against_the_model_description(probe_fmu, tmp_path, capsys, parameters, problem):
    path = scenario(tmp_path / "range.toml", {"p": (probe_fmu(), parameters)})
    assert main(["run", str(path), "--quiet", "--out", str(tmp_path / "run")]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert problem in err, err


def test_a_value_in_a_unit_of_the_right_dimension_is_converted_by_its_definition(probe_fmu, tmp_path):
    """degC is not in our own table; its UnitDefinitions BaseUnit (K = 1, offset 273.15) takes "300 K" to
    300 − 273.15 degC (the same subtraction in the test: exact equality)."""
    from rebcosim.master.scenario import load_scenario

    path = scenario(tmp_path / "ok.toml", {"p": (probe_fmu(), {"T_cold": "300 K", "t_end": "2 min"})})
    assert load_scenario(path).parameters["p"] == {"T_cold": 300.0 - 273.15, "t_end": 120.0}


# -- item 7, on the tape's own unit -----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "parameters, reason",
    [({"field_rate": -1.0}, "field_rate = -1.0: must be > 0 [T/s]"), ({"n": 0}, "n = 0.0: must be > 0 [-]")],
    ids=["field_rate", "n"],
)
def test_an_invalid_tape_parameter_shows_the_units_reason(parameters, reason):
    """The PEEC unit (on the cheapest grid, 4 × 9) refuses the parameter in fmi2ExitInitializationMode and logs
    why; the error names the unit, the call and that reason."""
    from rebcosim.fmus.build import build_cached

    unit = Unit("peec", build_cached("peec", "4x9"), parameters)
    with pytest.raises(UnitError, match=r"unit 'peec': fmi2ExitInitializationMode returned fmi2Error") as info:
        unit.instantiate(0.0, 1.0)
    unit.terminate()
    assert f"the unit said: fmi2ExitInitializationMode: parameter {reason}" in str(info.value)
