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


@pytest.mark.parametrize("kind", ["jacobi", "gauss_seidel"])
def test_a_unit_that_ends_first_in_a_step_without_rollback_ends_it_at_its_time(probe_fmu, tmp_path, capsys, kind):
    """Units that cannot get and set their FMU state: a, first in the order, ends at 0.55 s inside [0.5, 0.6]. No
    unit has stepped past that time yet, so b steps to 0.55 s (H = 0.05 s) and the last row holds both there.
    Jacobi gives b a.x of the step's start (b.y = 0.5 + 1), Gauss–Seidel the one a has just reached (0.55 + 1)."""
    from rebcosim.master.recorder import read_results

    fmu = probe_fmu("NoRollback", rollback=False)
    units = {"a": (fmu, {"t_end": 0.55}), "b": (fmu, {})}
    path = scenario(tmp_path / "first.toml", units, ["a.x -> b.u"], extra=f'[scheme]\nkind = "{kind}"\n')
    assert main(["run", str(path), "--quiet", "--out", str(tmp_path / "run")]) == EXIT_OK
    err = capsys.readouterr().err
    said = "the unit said: the model ends at t_end = 0.55 s; the run ends there"  # a's own log, not b's
    assert f"rebcosim: unit 'a' ended the simulation at t = 0.55 s (fmi2Terminated after fmi2DoStep); {said}" in err
    results = read_results(tmp_path / "run" / "results.h5")
    assert results["time"].tolist() == [0.0, 0.1, 0.2, 0.30000000000000004, 0.4, 0.5, 0.55]  # fmpy's grid k·0.1
    out = results["outputs"]
    assert out["a.x"][-1] == out["b.x"][-1] == 0.55
    assert out["b.y"][-1] == (0.5 if kind == "jacobi" else 0.55) + 1
    assert results["steps"]["H"][-1] == 0.55 - 0.5
    assert results["ended"].startswith("unit 'a' ended the simulation at t = 0.55 s")
    # each instance's messages in its own log (fmpy's printf proxy keeps one logger for all: told apart by
    # componentEnvironment), 6 steps each
    logs = {name: (tmp_path / "run" / "units" / f"{name}.log").read_text().splitlines()[1:] for name in "ab"}
    assert logs["a"][-1] == "discard [logEvents] the model ends at t_end = 0.55 s"
    assert logs["b"][-1] == "ok [logEvents] step 6 to t = 0.55 s" and len(logs["b"]) == 6


@pytest.mark.parametrize("rollback", [False, True], ids=["cannot-roll-back", "no-states-kept"])
def test_a_unit_that_ends_after_others_stepped_past_ends_the_run_at_the_step_start(
    probe_fmu, tmp_path, capsys, rollback
):
    """scheme.order = b, a: b has stepped to 0.6 s when a ends at 0.55 s, and cannot step back (it cannot set its
    FMU state, or the run kept none: no iteration, fixed steps, H_min = H). No row after 0.5 s would hold both
    units at one time, so the rows end at 0.5 s, complete, and the message and results.h5 say exactly that."""
    from rebcosim.master.recorder import read_results

    fmu = probe_fmu("Capable" if rollback else "NoRollback", rollback=rollback)
    units = {"a": (fmu, {"t_end": 0.55}), "b": (fmu, {})}
    path = scenario(tmp_path / "past.toml", units, ["a.x -> b.u"], extra='[scheme]\norder = ["b", "a"]\n')
    assert main(["run", str(path), "--quiet", "--out", str(tmp_path / "run")]) == EXIT_OK
    err = " ".join(capsys.readouterr().err.split())
    why = (
        "this run keeps no FMU states to step back to (no iteration, fixed steps, no step cuts)"
        if rollback
        else "'b' cannot get and set its FMU state (canGetAndSetFMUstate = false)"
    )
    hint = "put 'a' first in scheme.order" + (
        ", or set experiment.step_control.H_min below experiment.step so that the step is taken again up to that time"
        if rollback
        else "; the unit said: the model ends at t_end = 0.55 s"
    )
    grid = 6 * 0.1  # the step's end on fmpy's grid t0 + k·H: 0.6000000000000001
    said = (
        f"unit 'a' ended the simulation at t = 0.55 s (fmi2Terminated after fmi2DoStep) inside the step [0.5, {grid}]"
        f" s, after 'b' to t = {grid} s had stepped; {why}, so the results end at t = 0.5 s, the start of that step "
        "(no row after it would hold every unit at one time); for rows up to t = 0.55 s, " + hint
    )
    assert said in err, err
    results = read_results(tmp_path / "run" / "results.h5")
    assert results["time"].tolist() == [0.0, 0.1, 0.2, 0.30000000000000004, 0.4, 0.5]
    assert results["outputs"]["b.x"].tolist() == results["time"].tolist()  # every row at its time
    assert " ".join(results["ended"].split()) in err


# -- fmi2Fatal: no further call to any instance of that FMU -----------------------------------------------------
def test_after_fmi2fatal_no_instance_of_that_fmu_is_called_again(probe_fmu, tmp_path, traced, capsys):
    """FMI 2.0 §2.1.3: after fmi2Fatal "it is not possible to call any other function for any of the FMU instances".
    a returns fmi2Fatal in the step to 0.2 s; b is another instance of the same FMU, c an instance of another FMU
    (its own GUID). The step cuts allowed keep and free FMU states every step, and output.every = 2 leaves the row
    of 0.1 s pending: neither may call a or b again (the Probe traces any call after its fmi2Fatal; b counts as
    fatal too). c is terminated and freed as usual; the user sees a's own words; the rows end where the units last
    stood together (0 s: the pending row's outputs are no longer there to read)."""
    from rebcosim.master.recorder import read_results

    other = probe_fmu("Other", guid="{rebcosim-probe-other}", binary="own")
    units = {"a": (probe_fmu(), {"fatal_at": 0.15}), "b": (probe_fmu(), {}), "c": (other, {})}
    extra = "[experiment.step_control]\nH_min = 0.001\n"
    path = scenario(tmp_path / "fatal.toml", units, ["a.x -> b.u", "b.y -> c.u"], extra=extra)
    run = ["run", str(path), "--quiet", "--out", str(tmp_path / "run"), "--set", "output.every=2"]
    assert main(run) == EXIT_FAILED
    err = capsys.readouterr().err
    assert "unit 'a': fmi2DoStep returned fmi2Fatal (4): at t = 0.1 s, H = 0.1 s" in err, err
    assert "the unit said: fatal_at = 0.15 s reached: the probe's computations are corrupted" in err, err
    assert traced() == ["instantiate a", "instantiate b", "instantiate c", "terminate c", "free c"]
    assert list(traced.extraction.iterdir()) == []  # every extracted folder removed (the libraries stay loaded)
    assert read_results(tmp_path / "run" / "results.h5")["time"].tolist() == [0.0]


def test_a_call_after_fmi2fatal_is_refused_by_the_master(probe_fmu, traced):
    """The master's own guard: once a unit returned fmi2Fatal, its time-loop calls raise AfterFatal without
    reaching the FMU, and so do those of another instance of the same FMU after the driver has seen the fatal."""
    from rebcosim.master.errors import AfterFatal

    units = {"a": Unit("a", probe_fmu(), {"fatal_at": 0.05}), "b": Unit("b", probe_fmu(), {})}
    sim = CoSimulation(units, [], SchemeConfig(), StepConfig(H=0.1))
    sim.initialize(0.0, 1.0)
    with pytest.raises(UnitError, match="fmi2DoStep returned fmi2Fatal"):
        sim.run()
    a, b = units["a"], units["b"]
    port = a.port(["x"])
    with pytest.raises(AfterFatal, match="unit 'a': fmi2GetReal not called: it returned fmi2Fatal before"):
        a.get(port)
    sim.terminate(report=False)
    assert b.fatal  # spread at the clean-up: b was left as it was
    assert traced() == ["instantiate a", "instantiate b"]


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


#: a's discrete outputs into b's inputs of the same types (the Probe copies each input to its *_out after a step)
DISCRETE = ["a.n -> b.k", "a.mode -> b.mode_in", "a.b -> b.b_in", "a.label -> b.s_in"]


def held_values(out, previous: list[int]) -> None:
    """Assert b's copies of a's discrete outputs: after the step of row k, b.k_out = n, b.mode_out = 1 + n mod 3,
    b.b_out = n odd and b.s_out = "step n" for the a.n = ``previous[k]`` b was given (row 0: the start values)."""
    assert out["b.k_out"].tolist() == previous
    assert out["b.mode_out"].tolist() == [1] + [1 + i % 3 for i in previous[1:]]
    assert out["b.b_out"].tolist() == [False] + [i % 2 == 1 for i in previous[1:]]
    assert out["b.s_out"].tolist() == ["a"] + [f"step {i}" for i in previous[1:]]


@pytest.mark.parametrize("kind", ["jacobi", "gauss_seidel"])
def test_matching_non_real_connections_carry_their_values(probe_fmu, tmp_path, kind):
    """a.n (Integer), a.mode (Enumeration), a.b (Boolean) and a.label (String) feed b's inputs of the same types,
    with ZOH. Jacobi steps b with a's outputs of t_(k-1) (n = k − 1); Gauss–Seidel (a first) with those a has just
    computed for t_k (n = k). The String arrives as the text a gave, byte for byte."""
    from rebcosim.master.recorder import read_results

    units = {"a": (probe_fmu(), {}), "b": (probe_fmu(), {})}
    extra = f'[scheme]\nkind = "{kind}"\n'
    path = scenario(tmp_path / "typed.toml", units, DISCRETE, stop=0.5, extra=extra)
    assert main(["run", str(path), "--quiet", "--out", str(tmp_path / "run")]) == EXIT_OK
    out = read_results(tmp_path / "run" / "results.h5")["outputs"]
    held_values(out, [0, 0, 1, 2, 3, 4] if kind == "jacobi" else [0, 1, 2, 3, 4, 5])


def test_discrete_connections_are_held_whatever_the_hold(probe_fmu, tmp_path):
    """scheme.hold = "extrapolate", Jacobi: the Real connection a.x → b.u is extrapolated (b, without input_hold,
    gets the mean over the step, x_(k-1) + ½(x_(k-1) − x_(k-2)), so b.y = that + 1), but a's discrete outputs are
    held as they are: b copies n = k − 1 exactly. Extrapolated, the mode 1 + n mod 3 would leave the enumeration's
    range and the counts would be rounded halves."""
    from rebcosim.master.recorder import read_results

    units = {"a": (probe_fmu(), {}), "b": (probe_fmu(), {})}
    extra = '[scheme]\nhold = "extrapolate"\n'
    path = scenario(tmp_path / "held.toml", units, ["a.x -> b.u", *DISCRETE], stop=0.5, extra=extra)
    assert main(["run", str(path), "--quiet", "--out", str(tmp_path / "run")]) == EXIT_OK
    results = read_results(tmp_path / "run" / "results.h5")
    out, t = results["outputs"], results["time"]
    held_values(out, [0, 0, 1, 2, 3, 4])
    # rows 2…: the extrapolated mean; rel 1e-12: the grid times k·0.1 and the hold's arithmetic round differently
    expected = [t[k - 1] + 0.5 * (t[k - 1] - t[k - 2]) + 1 for k in range(2, 6)]
    assert out["b.y"][2:].tolist() == pytest.approx(expected, rel=1e-12)
    assert out["b.y"][1] == 1.0  # the first step has no history: a.x = 0 held


@pytest.mark.parametrize("acceleration", ["aitken", "iqn_ils"])
def test_an_iteration_accelerates_the_real_data_and_holds_the_discrete(probe_fmu, tmp_path, acceleration):
    """Jacobi iterated to tolerance: the Real loop a.x → b.u, b.y → a.u (fixed point b.y = t_k + 1, a.y = t_k + 2)
    is accelerated; the discrete connections go in as the last evaluation gave them, so from the second evaluation
    on b gets a's outputs of the step's end, and the step converges only when they hold: b copies n = k exactly.
    The acceleration sees the 2 Real scalars only."""
    from rebcosim.master.recorder import read_results
    from rebcosim.master.runner import build_simulation
    from rebcosim.master.scenario import load_scenario

    units = {"a": (probe_fmu(), {}), "b": (probe_fmu(), {})}
    # max_iterations = 30: Aitken from ω = 0.1 is still at a WRMS norm of 12 after the default 10 evaluations here
    extra = f'[scheme]\niteration = "tolerance"\nmax_iterations = 30\n[scheme.acceleration]\nkind = "{acceleration}"\n'
    path = scenario(tmp_path / "iter.toml", units, ["a.x -> b.u", "b.y -> a.u", *DISCRETE], stop=0.5, extra=extra)
    assert build_simulation(load_scenario(path)).acceleration.size == 2
    assert main(["run", str(path), "--quiet", "--out", str(tmp_path / "run")]) == EXIT_OK
    results = read_results(tmp_path / "run" / "results.h5")
    out, t = results["outputs"], results["time"]
    held_values(out, [0, 1, 2, 3, 4, 5])
    assert (results["steps"]["iterations"] >= 2).all()
    tol = load_scenario(path).scheme.convergence  # converged to the WRMS tolerance: |error| ≤ abs + rel·|value|
    for k in range(1, 6):
        assert abs(out["b.y"][k] - (t[k] + 1)) <= 10 * (tol.abs_tol + tol.rel_tol * (t[k] + 1))
        assert abs(out["a.y"][k] - (t[k] + 2)) <= 10 * (tol.abs_tol + tol.rel_tol * (t[k] + 2))


def test_a_discrete_loop_without_a_fixed_point_does_not_converge(probe_fmu, tmp_path, capsys):
    """a.b_not = ¬a.b_in feeds b.b_in and b.b_out = b.b_in feeds a.b_in: the loop flips forever, whatever the
    Real residual says (there is none). The iteration stops at max_iterations and the error names the value."""
    units = {"a": (probe_fmu(), {}), "b": (probe_fmu(), {})}
    extra = '[scheme]\niteration = "tolerance"\nmax_iterations = 4\n'
    path = scenario(tmp_path / "flip.toml", units, ["a.b_not -> b.b_in", "b.b_out -> a.b_in"], extra=extra)
    assert main(["run", str(path), "--quiet", "--out", str(tmp_path / "run")]) == EXIT_FAILED
    err = capsys.readouterr().err
    assert "coupling iteration did not converge at t = 0.0 s" in err, err
    # (a.b_not, b.b_out) from (true, false): → (true, true) → (false, true) → (false, false) → (true, false), so the
    # 4th evaluation took a.b_not = false in and gave true out
    changed = "the discrete value a.b_not → b.b_in still changed in the last evaluation (false in, true out)"
    assert f"{changed}: a discrete value converges only by holding" in err, err


def test_adaptive_steps_estimate_the_error_of_real_values_only(probe_fmu, tmp_path):
    """Step doubling compares the coarse step with two half steps; a.n counts doSteps, so it differs between them
    by 1, and the label's text too. Those are held values, not integrated ones: they have no error estimate, so
    with no Real connection every step is accepted and grows to H_max, and b still copies a's values exactly."""
    from rebcosim.master.recorder import read_results

    units = {"a": (probe_fmu(), {}), "b": (probe_fmu(), {})}
    extra = '[experiment.step_control]\nmode = "adaptive"\nH_max = 0.2\n'
    path = scenario(tmp_path / "adaptive.toml", units, DISCRETE, stop=1.0, extra=extra)
    assert main(["run", str(path), "--quiet", "--out", str(tmp_path / "run")]) == EXIT_OK
    results = read_results(tmp_path / "run" / "results.h5")
    assert (results["steps"]["rejected"] == 0).all()
    assert results["steps"]["H"].max() == pytest.approx(0.2)  # grown to H_max (factor_max per step)
    out = results["outputs"]
    rows = len(results["time"])
    assert out["a.n"].tolist() == [2 * k for k in range(rows)]  # the accepted result: two half steps per step
    # Jacobi: b's second half step takes a's count of the midpoint, one less than a's at the step's end
    assert out["b.k_out"][1:].tolist() == [2 * k - 1 for k in range(1, rows)]


def test_string_codes_survive_a_checkpoint_and_do_not_pile_up(probe_fmu):
    """a.label changes every step ("step n"): the table of String codes keeps only what the coupling states hold
    (at most 3 codes per String scalar beyond the slack), and a checkpoint restored into a new simulation carries
    the texts, so both go on identically."""
    import pickle

    from rebcosim.master.config import Connection
    from rebcosim.master.strings import SLACK

    def simulation():
        units = {"a": Unit("a", probe_fmu(), {}), "b": Unit("b", probe_fmu(), {})}
        conn = [Connection("a", ("label",), "b", ("s_in",))]
        return CoSimulation(units, conn, SchemeConfig(), StepConfig(H=0.001))

    sim = simulation()
    sim.initialize(0.0, 1.0)
    sim.run(0.6)
    assert len(sim.graph.strings) <= 3 + SLACK
    assert sim.units["b"].get_value("s_out") == "step 599"  # Jacobi: b got a's label of the step's start
    saved = pickle.loads(pickle.dumps(sim.checkpoint()))
    sim.run(0.7)
    again = simulation()
    again.initialize(0.0, 1.0)
    again.restore(saved)
    again.run(0.7)
    assert again.coupling_values() == sim.coupling_values() == {"a.label → b.s_in": ["step 700"]}
    assert again.units["b"].get_value("s_out") == sim.units["b"].get_value("s_out") == "step 699"
    sim.terminate()
    again.terminate()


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
    from rebcosim.master.prepare import prepare
    from rebcosim.master.scenario import load_scenario

    path = scenario(tmp_path / "ok.toml", {"p": (probe_fmu(), {"T_cold": "300 K", "t_end": "2 min"})})
    assert prepare(load_scenario(path)).parameters["p"] == {"T_cold": 300.0 - 273.15, "t_end": 120.0}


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
