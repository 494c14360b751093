"""The ``rebcosim`` command line (master/cli.py): runs, exit codes, and one clear message instead of a traceback."""

import os
import subprocess
import sys
from pathlib import Path

import h5py
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rebcosim.master import scenario as scenario_module
from rebcosim.master.cli import EXIT_FAILED, EXIT_OK, EXIT_USAGE, main

ROOT = Path(__file__).resolve().parents[2]
OSCILLATOR = str(ROOT / "scenarios" / "oscillator.toml")
SHORT = [OSCILLATOR, "--set", "experiment.stop=0.02", "--quiet"]  # 20 macro-steps of the oscillator


def test_the_default_scenario_is_quick():
    # README: `rebcosim run` runs the REBCO tape at the CI resolutions (issue 8); running it here would build FMUs
    assert scenario_module.DEFAULT_SCENARIO == ROOT / "scenarios" / "quick.toml"
    assert scenario_module.DEFAULT_SCENARIO.is_file()


def test_run_without_a_scenario_runs_the_default(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(scenario_module, "DEFAULT_SCENARIO", Path(OSCILLATOR))  # a cheap stand-in for quick.toml
    assert main(["run", *SHORT[1:]]) == EXIT_OK
    with h5py.File(tmp_path / "results" / "oscillator" / "results.h5", "r") as f:
        assert f["time"].shape == (21,)  # t0 and 20 steps of H = 1 ms (scenarios/oscillator.toml)
        assert f["outputs/s1/x"][0] == 1.0  # x0 = 1 in the scenario


def test_run_options_reach_the_run(tmp_path):
    out = tmp_path / "run"
    code = main(["run", *SHORT, "--out", str(out), "--checkpoint-every", "5"])
    assert code == EXIT_OK
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["step_000000015.ckpt", "step_000000020.ckpt"]
    assert main(["resume", str(out), "--quiet"]) == EXIT_OK
    assert "checkpoint_every = 5" in (out / "scenario.toml").read_text()


def test_a_name_with_dot_dot_writes_nothing_outside_results(tmp_path, monkeypatch, capsys):
    work = tmp_path / "a" / "b"
    work.mkdir(parents=True)
    monkeypatch.chdir(work)
    assert main(["run", *SHORT, "--set", "name=../../x"]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert "name: '../../x' holds '/'" in err and "(from --set name=../../x)" in err, err
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["a", "b"]  # no results/, no x/


def test_too_many_planned_steps_are_refused_before_the_run(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", *SHORT, "--out", str(out), "--set", "experiment.max_steps=10"]) == EXIT_USAGE
    assert "(stop − start) / step = 20 macro-steps, more than max_steps = 10" in capsys.readouterr().err
    assert not out.exists()  # refused before the run folder was made


def test_a_unit_the_preparation_cannot_build_is_refused_before_the_run(tmp_path, capsys):
    # loading validates the scenario without building anything; prepare() then builds and reports the failure
    out = tmp_path / "run"
    argv = ["run", *SHORT, "--out", str(out), "--set", "units.s2.build_options.bogus=1.0"]
    assert main(argv) == EXIT_USAGE
    err = capsys.readouterr().err
    assert err.startswith("rebcosim: error: invalid scenario:") and "Traceback" not in err, err
    assert "units.s2.build: oscillator.coupled: test FMU 'coupled': unknown parameter(s) ['bogus']" in err, err
    assert not out.exists()  # refused before the run folder was made


def test_a_run_whose_steps_are_cut_stops_at_max_steps(tmp_path, capsys):
    # 20 planned steps of 1 ms; s1 discards every step longer than 0.5 ms, so the run needs more and stops at 25
    cuts = ["units.s1.parameters.discard_start=0", "units.s1.parameters.discard_stop=1",
            "units.s1.parameters.discard_max_step=5e-4", "experiment.step_control.H_min=1e-4"]  # fmt: skip
    argv = ["run", *SHORT, "--out", str(tmp_path / "run"), "--set", "experiment.max_steps=25"]
    assert main([*argv, *(a for c in cuts for a in ("--set", c))]) == EXIT_FAILED
    err = capsys.readouterr().err
    assert "the run failed: 25 accepted macro-steps (experiment.max_steps) reached at t = 0.00" in err, err
    with h5py.File(tmp_path / "run" / "results.h5", "r") as f:
        assert f["steps/t"].shape == (25,) and f["time"].shape == (26,)  # every accepted step is kept


def test_the_console_script_prints_one_message_and_no_traceback(tmp_path):
    bad = tmp_path / "bad.toml"
    text = '[experiment]\nstop = "later"\nstep = 0.1\n[units.a]\nfmu = "none.fmu"\n'
    bad.write_text(text + '[units.b]\nfmu = "b.fmu"\nparams = {}\n')
    env = dict(os.environ, REBCOSIM_DEBUG="")
    proc = subprocess.run(
        [sys.executable, "-m", "rebcosim.master.cli", "run", str(bad)], capture_output=True, text=True, env=env
    )
    assert proc.returncode == EXIT_USAGE
    assert "Traceback" not in proc.stderr
    assert proc.stderr.startswith("rebcosim: error: 3 problem(s) in the scenario:")
    assert "experiment.stop: 'later' is not '<number> <unit>'" in proc.stderr
    assert "units.b.params: unknown key (allowed here: fmu, build, grid, build_options, parameters)" in proc.stderr
    assert "units.a.fmu: no FMU file at" in proc.stderr  # found beside the schema problems


@pytest.mark.parametrize(
    "argv, code, text",
    [
        (["run", "missing.toml"], EXIT_USAGE, "no such scenario file"),
        (["run", *SHORT, "--set", "scheme.kind"], EXIT_USAGE, "expected section.key=value"),
        (["run", *SHORT, "--set", "experiment.step=0.5"], EXIT_OK, None),  # bigger than stop: one clipped step
        (["run", *SHORT, "--set", "experiment.step_control.H_min=1e-5", "--set", "units.s1.parameters.discard_start=0",
          "--set", "units.s1.parameters.discard_stop=1", "--set", "units.s1.parameters.discard_max_step=1e-6"],
         EXIT_FAILED, "the run failed: macro-step fell below its minimum"),
        (["resume", "nowhere"], EXIT_USAGE, "no such scenario file"),
    ],
)  # fmt: skip
def test_exit_codes_and_messages(tmp_path, monkeypatch, capsys, argv, code, text):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == code
    err = capsys.readouterr().err
    if text:
        assert err.startswith("rebcosim: error:") and text in err, err
        assert "Traceback" not in err


def test_fmu_subcommand_delegates(monkeypatch):
    import rebcosim.fmus.cli as fmu_cli

    seen = []
    monkeypatch.setattr(fmu_cli, "main", lambda argv: seen.append(argv) or 0)
    assert main(["fmu", "build", "peec", "--grid", "2x3"]) == 0
    assert seen == [["build", "peec", "--grid", "2x3"]]


_keys = st.sampled_from(
    [
        "experiment.stop",
        "experiment.step",
        "experiment.step_control.H_min",
        "experiment.step_control.mode",
        "units.s1.parameters.m",
        "units.s2.fmu",
        "units.s9.build",
        "scheme.kind",
        "scheme.hold",
        "scheme.iteration",
        "scheme.max_iterations",
        "scheme.acceleration.kind",
        "output.variables",
        "output.every",
        "connections",
        "bogus.key",
    ]
)
_values = st.one_of(
    st.sampled_from(["0", "-1", "1e-3", "nan", "inf", "true", "[]", '["s1.x"]', "jacobi", "aitken", "5 T", "2 ms"]),
    st.text(alphabet="abc.[]=-0123 ", max_size=8),
)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(sets=st.lists(st.tuples(_keys, _values), min_size=1, max_size=3))
def test_random_overrides_never_escape_as_exceptions(tmp_path_factory, capsys, sets):
    out = tmp_path_factory.mktemp("hyp")
    argv = ["run", OSCILLATOR, "--quiet", "--out", str(out)]
    for key, value in sets:
        argv += ["--set", f"{key}={value}"]
    argv += ["--set", "experiment.stop=0.005"]  # keep every accepted run to a few steps
    code = main(argv)
    err = capsys.readouterr().err
    assert code in (EXIT_OK, EXIT_FAILED, EXIT_USAGE)
    assert "Traceback" not in err and "internal error" not in err, err
    if code != EXIT_OK:
        assert err.startswith("rebcosim: error:")
