"""Signals sent to a child ``rebcosim run`` while a unit is inside doStep (master/signals.py, master/cli.py).

The oscillator's mass unit waits 50 ms of wall time in every doStep (``step_wall``,
master/oscillator_units/linear_slave.py), so a signal arrives inside doStep with a probability above 99 %: the
master's own work per step is ~0.1 ms. Rows are flushed only at the end (``output.flush_interval = 100 s``), so rows
in the file after the signal show the flush on the way out; the FMUs are extracted into the child's own TMPDIR,
which must be empty after it.
"""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
OSCILLATOR = str(ROOT / "scenarios" / "oscillator.toml")


def run_and_signal(tmp_path, signum) -> tuple[subprocess.CompletedProcess, Path]:
    out, tmp = tmp_path / "run", tmp_path / "tmp"
    tmp.mkdir()
    argv = [sys.executable, "-m", "rebcosim.master.cli", "run", OSCILLATOR, "--quiet", "--out", str(out),
            "--set", "units.s1.parameters.step_wall=0.05", "--set", "output.flush_interval=100"]  # fmt: skip
    proc = subprocess.Popen(argv, env=dict(os.environ, TMPDIR=str(tmp)), stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not (out / "iterations.log").exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)  # some 20 steps of 50 ms in
    assert proc.poll() is None, proc.stderr.read()
    os.kill(proc.pid, signum)
    _, err = proc.communicate(timeout=60)
    return subprocess.CompletedProcess(argv, proc.returncode, "", err), out


@pytest.mark.parametrize("signum, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)], ids=["SIGINT", "SIGTERM"])
def test_a_signal_inside_do_step_stops_cleanly_with_the_rows_flushed(tmp_path, signum, status):
    proc, out = run_and_signal(tmp_path, signum)
    name = signal.Signals(signum).name
    assert proc.returncode == status, proc.stderr
    assert f"rebcosim: error: {name} received; stopped at t = " in proc.stderr, proc.stderr
    assert "fmi2" not in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    with h5py.File(out / "results.h5", "r", libver="latest", swmr=True) as f:
        steps, time_ = f["steps/t"][:], f["time"][:]
    assert 5 <= steps.size < 200, steps.size  # stopped about a second in (10 000 steps planned)
    assert time_.size == steps.size + 1 and time_[-1] == steps[-1]  # every accepted step's row was flushed
    np.testing.assert_allclose(np.diff(time_), 1e-3, rtol=1e-9)  # the fixed 1 ms steps, none cut short
    stopped = float(proc.stderr.split("stopped at t = ")[1].split(" s")[0])
    assert stopped == time_[-1]
    assert not any((tmp_path / "tmp").iterdir()), list((tmp_path / "tmp").iterdir())  # extracted FMUs removed
