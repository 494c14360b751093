"""HDF5 results and the iteration log (master/recorder.py).

The synthetic tests drive the Recorder with a fake driver whose outputs are known functions of the step
number, so every value read back can be checked exactly (HDF5 stores float64 bit for bit). The kill test
runs a real scenario in a subprocess, SIGKILLs it mid-run and reads the file it left.
"""

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np
import pytest
import tomli_w

from rebcosim.master.prepare import prepare
from rebcosim.master.recorder import LOG, Recorder, read_results
from rebcosim.master.scenario import load_scenario


class FakeUnit:
    """Output ``name[i]`` = base + step·i (a scalar: base + step/2): known exactly at every step."""

    def __init__(self, sim, base):
        self.sim, self.base = sim, base

    def port(self, names):
        return [int(n.split("[")[1][:-1]) if "[" in n else 0.5 for n in names]

    def get(self, port):
        return np.array([self.base + self.sim.step_index * i for i in port], dtype=float)

    def get_values(self, kind, names):  # the non-Real outputs (the IO source's Integer `steps`): the step index
        return [self.sim.step_index for _ in names]


@dataclass
class FakeRecord:
    t: float
    H: float
    iterations: int
    residuals: list
    relaxation: float | None
    energy_residual: float | None
    wall_units: dict
    wall_master: float
    rejected: int
    energy_ports: dict = field(default_factory=dict)
    error: float | None = None
    extra: dict = field(default_factory=dict)


class FakeSim:
    def __init__(self):
        self.t, self.step_index = 0.0, 0
        self.units = {"src": FakeUnit(self, 100.0), "snk": FakeUnit(self, -5.0)}

    def step(self, H):
        self.t += H
        self.step_index += 1
        k = self.step_index
        return FakeRecord(
            t=self.t,
            H=H,
            iterations=k % 3 + 1,
            residuals=[10.0**-j for j in range(k % 3 + 1)],
            relaxation=0.5,
            energy_residual=1e-3 * k,
            wall_units={"src": 1e-4, "snk": 2e-4},
            wall_master=3e-5,
            rejected=k % 2,
        )


def io_doc(io_fmus, **output):
    return {
        "name": "io",
        "experiment": {"start": 0.0, "stop": 1.0, "step": 0.1},
        "units": {"src": {"fmu": str(io_fmus["source"])}, "snk": {"fmu": str(io_fmus["sink"])}},
        "connections": ["src.theta[*] -> snk.theta[*]", "snk.F[*] -> src.F[*]"],
        "scheme": {"kind": "gauss_seidel", "iteration": "fixed", "max_iterations": 3},
        "output": output,
    }


def resolved_io(tmp_path, io_fmus, **output):
    path = tmp_path / "io.toml"
    path.write_text(tomli_w.dumps(io_doc(io_fmus, **output)))
    return prepare(load_scenario(path))


@pytest.mark.parametrize("every", [1, 3])
def test_recorder_writes_what_it_was_given(tmp_path, io_fmus, every):
    resolved = resolved_io(tmp_path, io_fmus)
    sim = FakeSim()
    recorder = Recorder(tmp_path / "run", resolved, every=every, flush_interval=0.0)
    recorder.on_start(sim)
    for _ in range(7):
        recorder.on_step(sim, sim.step(0.25))
    recorder.on_end(sim)
    data = read_results(recorder.path)
    # rows: the initial state, every `every`-th step, and always the last step (7)
    steps_recorded = [0] + [k for k in range(1, 8) if k % every == 0 or k == 7]
    np.testing.assert_array_equal(data["time"], 0.25 * np.array(steps_recorded))
    theta = data["outputs"]["src.theta"]
    assert theta.shape == (len(steps_recorded), 4)  # the IO source's theta[1..4] as one 2-D dataset
    expected = 100.0 + np.outer(steps_recorded, np.arange(1, 5))  # FakeUnit: base + step·i
    np.testing.assert_array_equal(theta, expected)
    assert data["outputs"]["src.energy"].shape == (len(steps_recorded),)
    assert data["outputs"]["src.steps"].dtype == np.int32  # an Integer output: recorded as such
    assert data["outputs"]["src.steps"].tolist() == steps_recorded
    np.testing.assert_array_equal(data["steps"]["iterations"], [k % 3 + 1 for k in range(1, 8)])
    np.testing.assert_array_equal(data["steps"]["rejected"], [k % 2 for k in range(1, 8)])
    np.testing.assert_array_equal(data["steps"]["residual"], [10.0 ** -(k % 3) for k in range(1, 8)])
    residuals = data["steps"]["residuals"]
    assert residuals.shape == (7, 3)  # max_iterations = 3 columns, NaN-padded
    assert np.isnan(residuals[2, 1]) and residuals[1, 2] == 1e-2  # step 3: one residual; step 2: three
    np.testing.assert_array_equal(data["steps"]["wall.snk"], np.full(7, 2e-4))
    assert data["scenario"]["experiment"]["step"] == 0.1
    with h5py.File(recorder.path) as f:
        assert list(f["outputs/snk/F"].attrs["variables"]) == [f"F[{i}]" for i in range(1, 5)]
        assert "[experiment]" in f.attrs["scenario_toml"]
    log = (tmp_path / "run" / LOG).read_text().splitlines()
    assert log[1].split()[:4] == ["TimeWindow", "Time", "H", "Iterations"]
    assert len(log) == 2 + 7 and log[-1].split()[0] == "7"


def recorded(tmp_path, io_fmus, steps: int, flush_interval: float):
    """A Recorder on the IO scenario that has seen ``steps`` steps of 0.1 s from FakeSim (not closed)."""
    sim = FakeSim()
    recorder = Recorder(tmp_path / "run", resolved_io(tmp_path, io_fmus), flush_interval=flush_interval)
    recorder.on_start(sim)
    for _ in range(steps):
        recorder.on_step(sim, sim.step(0.1))
    return recorder


def test_buffered_rows_reach_the_file_on_flush(tmp_path, io_fmus):
    recorder = recorded(tmp_path, io_fmus, 5, flush_interval=3600.0)
    assert read_results(recorder.path)["time"].shape == (1,)  # only the initial row is on disk yet
    assert recorder.mark()["rows"] == 6  # mark() flushes: what a checkpoint counts is on disk
    assert read_results(recorder.path)["time"].shape == (6,)
    recorder.close()


KILL_SCRIPT = """
import sys
from rebcosim.master.runner import run_scenario
from rebcosim.master.scenario import load_scenario
run_scenario(load_scenario(sys.argv[1]), out_dir=sys.argv[2], quiet=True)
import os
os._exit(0)  # as the rebcosim console script: no interpreter teardown after the run (rebcosim.master.cli.console)
"""


def _wait_for_rows(path: Path, rows: int, proc, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            pytest.fail(f"the run ended (rc {proc.returncode}) before it could be killed")
        if path.exists():
            try:
                with h5py.File(path, "r", libver="latest", swmr=True) as f:
                    if f["time"].shape[0] >= rows:
                        return
            except OSError:
                pass  # not yet created far enough to open
        time.sleep(0.05)
    pytest.fail("no results appeared")


def test_a_row_cut_short_by_a_kill_is_not_read(tmp_path, io_fmus):
    """A kill inside flush() can leave the datasets of a row group at different lengths, or /time resized but its
    new row not yet written (the fill value 0, after a positive time). read_results keeps the rows every dataset
    holds and cuts at a time that does not increase."""
    recorder = recorded(tmp_path, io_fmus, 4, flush_interval=0.0)
    recorder.close()
    with h5py.File(recorder.path, "a") as f:  # what a kill leaves: the next row begun in some datasets only
        for name in ("time", "outputs/src/theta", "steps/t"):
            f[name].resize(f[name].shape[0] + 1, axis=0)
        assert f["time"][-1] == 0.0  # resized, never written: HDF5's fill value
    data = read_results(recorder.path)
    np.testing.assert_allclose(data["time"], 0.1 * np.arange(5), rtol=0, atol=1e-12)
    assert data["outputs"]["src.theta"].shape == (5, 4) and data["outputs"]["snk.F"].shape == (5, 4)
    assert all(column.shape[0] == 4 for column in data["steps"].values())


def test_results_are_readable_after_the_run_is_killed(tmp_path, io_fmus):
    # 20 000 steps: minutes of work, killed after 50 rows are on disk
    doc = io_doc(io_fmus, flush_interval=0.0)
    doc["experiment"].update(stop=2000.0)
    scenario = tmp_path / "long.toml"
    scenario.write_text(tomli_w.dumps(doc))
    run_dir = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-c", KILL_SCRIPT, str(scenario), str(run_dir)])
    try:
        _wait_for_rows(run_dir / "results.h5", 50, proc)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    data = read_results(run_dir / "results.h5")
    n = data["time"].shape[0]
    assert n >= 50
    # consistent lengths; time is 0, 0.1, 0.2, … (H = 0.1, accumulated as the driver does: t += H)
    assert data["outputs"]["src.theta"].shape[0] == n and data["outputs"]["snk.F"].shape[0] == n
    assert n - 1 <= data["steps"]["t"].shape[0] <= n
    np.testing.assert_allclose(data["time"], 0.1 * np.arange(n), rtol=0, atol=1e-9 * n)
    # the rows before the kill equal those of an uninterrupted run of the same scenario (deterministic units);
    # the reference stops at row n - 1, whose last step may be clipped by an ulp at its stop time: compare before
    short = dict(doc, experiment=dict(doc["experiment"], stop=0.1 * (n - 1)))
    scenario.write_text(tomli_w.dumps(short))
    subprocess.run([sys.executable, "-c", KILL_SCRIPT, str(scenario), str(tmp_path / "ref")], check=True)
    reference = read_results(tmp_path / "ref" / "results.h5")
    for key in ("src.theta", "snk.F", "snk.x"):
        np.testing.assert_array_equal(data["outputs"][key][: n - 1], reference["outputs"][key][: n - 1])
    assert json.loads(json.dumps(data["scenario"]))["name"] == "io"


def test_a_non_finite_output_stops_the_run_and_keeps_the_finite_rows(tmp_path, io_fmus):
    from rebcosim.master.recorder import NonFiniteOutput

    resolved = resolved_io(tmp_path, io_fmus)
    sim = FakeSim()
    recorder = Recorder(tmp_path / "run", resolved, flush_interval=3600.0)
    recorder.on_start(sim)
    recorder.on_step(sim, sim.step(0.1))
    sim.units["snk"].base = float("inf")
    with pytest.raises(NonFiniteOutput, match=r"output snk\.\S+ is not finite at t = 0\.2 s"):
        recorder.on_step(sim, sim.step(0.1))
    recorder.close()
    data = read_results(recorder.path)
    assert data["time"].shape == (2,) and data["outputs"]["snk.F"].shape == (2, 4)  # rows at t = 0 and 0.1


def test_oscillator_run_records_energy_ports_and_log_columns(tmp_path):
    # scenarios/oscillator.toml declares the power bond (s2.F, s1.x): its two port residuals are recorded
    root = Path(__file__).resolve().parents[2]
    resolved = load_scenario(root / "scenarios" / "oscillator.toml", ["experiment.stop=0.05"])
    from rebcosim.master.runner import run_scenario

    result = run_scenario(resolved, out_dir=tmp_path / "osc", quiet=True)
    data = read_results(result.results)
    ports = data["steps"]["energy.s2.F|F"] + data["steps"]["energy.s2.F|x"]
    np.testing.assert_allclose(ports, data["steps"]["energy_residual"], rtol=1e-12, atol=0)  # a sum, rounding only
    # fixed H = 1 ms; each step's H is a difference of time points, so equal to 1e-3 up to rounding of t ≈ 0.05
    np.testing.assert_allclose(data["steps"]["H"], np.full(50, 1e-3), rtol=1e-12, atol=0)
    assert np.all(data["steps"]["wall.s1"] > 0) and np.all(data["steps"]["wall_master"] > 0)
    header = (tmp_path / "osc" / LOG).read_text().splitlines()[1].split()
    assert header == ["TimeWindow", "Time", "H", "Iterations", "ResNorm", "Relaxation", "EnergyResidual", "Rejected",
                      "WallMaster", "Wall(s1)", "Wall(s2)"]  # fmt: skip


FULL_DISK = """
import resource, signal, sys
from rebcosim.master.cli import console
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write beyond the limit then fails with EFBIG, as on a full disk
resource.setrlimit(resource.RLIMIT_FSIZE, (1_000_000, 1_000_000))
sys.argv = ["rebcosim", "run", sys.argv[1], "--quiet", "--out", sys.argv[2], "--set", "output.flush_interval=0.2"]
console()
"""


def test_a_full_disk_gives_one_message_and_keeps_the_rows(tmp_path):
    # the oscillator's 10 000 steps write ~2 MB of results; a 1 MB file-size limit stops the writes part way
    out = tmp_path / "run"
    scenario = str(Path(__file__).resolve().parents[2] / "scenarios" / "oscillator.toml")
    proc = subprocess.run([sys.executable, "-c", FULL_DISK, scenario, str(out)], capture_output=True, text=True)
    assert proc.returncode == 1, proc.stderr
    assert proc.stderr.startswith(f"rebcosim: error: the run failed: cannot write {out / 'results.h5'}: File too "
                                  "large (a full disk or a file-size limit); at least the "), proc.stderr  # fmt: skip
    assert proc.stderr.count("\n") == 1, proc.stderr  # one message, no h5py tracebacks
    kept = int(proc.stderr.split("at least the ")[1].split(" rows")[0])
    results = read_results(out / "results.h5")
    assert 100 < kept <= len(results["time"]) < 10001
