"""``output.snapshots``: the scenario key (master/scenario.py) and its wiring into the units (master/runner.py).

A small pythonfmu unit with the two snapshot parameters (``snapshot_dir``: String, ``snapshot_interval``:
Real, as fmus/slave.py declares them) writes one text file per snapshot, holding the time and the parameters it
was given; the IO test units have no such parameters and must get nothing.
"""

import textwrap

import pytest
import tomli_w

from rebcosim.master.prepare import prepare
from rebcosim.master.progress import ProgressBar
from rebcosim.master.runner import SNAPSHOT_DIR, resume_run, run_scenario, snapshot_parameters
from rebcosim.master.scenario import ScenarioError, load_scenario

SNAP_UNIT = textwrap.dedent(
    '''
    """Test unit: x' = 1; with snapshot_dir set writes snap_<n>.txt ("t interval") when a snapshot is due."""
    import os
    import pickle

    from pythonfmu.fmi2slave import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real, String


    class SnapUnit(Fmi2Slave):
        description = "rebcosim test unit with snapshot parameters"

        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.x, self.t, self.count, self.next = 0.0, 0.0, 0, 0.0
            self.snapshot_dir, self.snapshot_interval = "", 0.0
            fixed = dict(causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed)
            self.register_variable(String("snapshot_dir", **fixed))
            self.register_variable(Real("snapshot_interval", **fixed))
            self.register_variable(Real("x", causality=Fmi2Causality.output))

        def exit_initialization_mode(self):
            self._snap()

        def do_step(self, current_time, step_size):
            self.x += step_size
            self.t = current_time + step_size
            self._snap()
            return True

        def _snap(self):
            if not self.snapshot_dir or self.t < self.next - 1e-9:
                return
            os.makedirs(self.snapshot_dir, exist_ok=True)
            with open(os.path.join(self.snapshot_dir, f"snap_{self.count:03d}.txt"), "w") as fh:
                fh.write(f"{self.t!r} {self.snapshot_interval!r}")
            self.count += 1
            self.next = self.t + self.snapshot_interval if self.snapshot_interval > 0 else self.t

        def _get_fmu_state(self):
            return {"x": self.x, "t": self.t, "count": self.count, "next": self.next}

        def _set_fmu_state(self, state):
            self.x, self.t, self.count, self.next = state["x"], state["t"], state["count"], state["next"]

        @staticmethod
        def _fmu_state_to_bytes(state):
            return pickle.dumps(state)

        @staticmethod
        def _fmu_state_from_bytes(state):
            return pickle.loads(state)
    '''
)


@pytest.fixture(scope="module")
def snap_fmu(tmp_path_factory):
    from pythonfmu.builder import FmuBuilder

    folder = tmp_path_factory.mktemp("snap_unit")
    script = folder / "snap_unit.py"
    script.write_text(SNAP_UNIT)
    return FmuBuilder.build_FMU(script, dest=folder, canGetAndSetFMUstate=True, canSerializeFMUstate=True)


def write_scenario(tmp_path, units: dict, output: dict, stop=1.0, name="snap"):
    doc = {"name": name, "experiment": {"start": 0.0, "stop": stop, "step": 0.1}, "units": units, "output": output}
    path = tmp_path / f"{name}.toml"
    path.write_text(tomli_w.dumps(doc))
    return path


def snapshots_of(folder) -> list[tuple[float, float]]:
    """(t, interval) of each snapshot file, in file order."""
    return [tuple(float(v) for v in p.read_text().split()) for p in sorted(folder.glob("snap_*.txt"))]


# ------------------------------------------------------------------------------------------ the key


@pytest.mark.parametrize("value, expected", [("12 s", 12.0), ("2 min", 120.0), (0, 0.0), (0.25, 0.25)])
def test_snapshots_key_takes_a_time(tmp_path, io_fmus, value, expected):
    path = write_scenario(tmp_path, {"src": {"fmu": str(io_fmus["source"])}}, {"snapshots": value})
    assert load_scenario(path).model.output.snapshots == expected  # quantities.py: 1 min = 60 s


def test_snapshots_default_off(tmp_path, io_fmus):
    path = write_scenario(tmp_path, {"src": {"fmu": str(io_fmus["source"])}}, {})
    resolved = prepare(load_scenario(path))
    assert resolved.model.output.snapshots is None
    assert snapshot_parameters(resolved, tmp_path) == {}


@pytest.mark.parametrize(
    "value, message",
    [
        (-1.0, "output.snapshots = -1.0: input should be greater than or equal to 0"),
        ("12 m", "expected a time [s]"),
        ("often", "is not '<number> <unit>'"),
        (True, "expected a time [s], got the boolean True"),
    ],
)
def test_bad_snapshots_values_name_the_key(tmp_path, io_fmus, value, message):
    path = write_scenario(tmp_path, {"src": {"fmu": str(io_fmus["source"])}}, {"snapshots": value})
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert len(info.value.problems) == 1
    assert "output.snapshots" in info.value.problems[0] and message in info.value.problems[0]


# ------------------------------------------------------------------------------------------ the wiring


def test_units_without_snapshot_parameters_get_nothing(tmp_path, io_fmus):
    units = {"src": {"fmu": str(io_fmus["source"])}, "snk": {"fmu": str(io_fmus["sink"])}}
    path = write_scenario(tmp_path, units, {"snapshots": 0.2})
    resolved = prepare(load_scenario(path))
    assert snapshot_parameters(resolved, tmp_path / "run") == {}
    run_scenario(resolved, out_dir=tmp_path / "run", quiet=True)
    assert not (tmp_path / "run" / SNAPSHOT_DIR).exists()


def test_a_unit_with_snapshot_parameters_writes_into_the_run_folder(tmp_path, snap_fmu, io_fmus):
    units = {"a": {"fmu": str(snap_fmu)}, "src": {"fmu": str(io_fmus["source"])}}
    path = write_scenario(tmp_path, units, {"snapshots": "0.3 s"})
    resolved = prepare(load_scenario(path))
    out = tmp_path / "run"
    wired = snapshot_parameters(resolved, out)
    assert wired == {"a": {"snapshot_dir": str((out / SNAPSHOT_DIR / "a").resolve()), "snapshot_interval": 0.3}}
    run_scenario(resolved, out_dir=out, quiet=True)
    # due at t = 0 (initialisation), then at the first step end ≥ t_last + 0.3 s: 0.3, 0.6, 0.9 (steps of 0.1 s)
    times = [t for t, _ in snapshots_of(out / SNAPSHOT_DIR / "a")]
    assert times == pytest.approx([0.0, 0.3, 0.6, 0.9], abs=1e-9)  # float sums of 0.1: 1e-9 is the unit's own slack
    assert {interval for _, interval in snapshots_of(out / SNAPSHOT_DIR / "a")} == {0.3}
    # a new run into the same folder replaces the old series instead of mixing with it
    (out / SNAPSHOT_DIR / "a" / "snap_999.txt").write_text("0.0 0.0")
    run_scenario(resolved, out_dir=out, quiet=True)
    assert len(snapshots_of(out / SNAPSHOT_DIR / "a")) == 4


def test_a_snapshot_dir_the_scenario_sets_wins(tmp_path, snap_fmu):
    own = tmp_path / "mine"
    units = {"a": {"fmu": str(snap_fmu), "parameters": {"snapshot_dir": str(own), "snapshot_interval": 0.5}}}
    resolved = prepare(load_scenario(write_scenario(tmp_path, units, {"snapshots": 0.2})))
    assert snapshot_parameters(resolved, tmp_path / "run") == {}
    run_scenario(resolved, out_dir=tmp_path / "run", quiet=True)
    assert [t for t, _ in snapshots_of(own)] == pytest.approx([0.0, 0.5, 1.0], abs=1e-9)
    assert not (tmp_path / "run" / SNAPSHOT_DIR / "a").exists()


def test_resume_continues_the_snapshot_series(tmp_path, snap_fmu, monkeypatch):
    # interrupted after step 7, resumed from the checkpoint of step 5: the series equals the uninterrupted run's
    units = {"a": {"fmu": str(snap_fmu)}}
    path = write_scenario(tmp_path, units, {"snapshots": 0.2, "checkpoint_every": 5, "flush_interval": 0.0})
    run_scenario(load_scenario(path), out_dir=tmp_path / "ref", quiet=True)
    original = ProgressBar.on_step

    def interrupt(self, sim, record):
        original(self, sim, record)
        if sim.step_index == 7:
            raise KeyboardInterrupt

    monkeypatch.setattr(ProgressBar, "on_step", interrupt)
    with pytest.raises(KeyboardInterrupt):
        run_scenario(load_scenario(path), out_dir=tmp_path / "cut", quiet=True)
    monkeypatch.setattr(ProgressBar, "on_step", original)
    resume_run(tmp_path / "cut", quiet=True)
    reference = snapshots_of(tmp_path / "ref" / SNAPSHOT_DIR / "a")
    assert [t for t, _ in reference] == pytest.approx([0.0, 0.2, 0.4, 0.6, 0.8, 1.0], abs=1e-9)
    assert snapshots_of(tmp_path / "cut" / SNAPSHOT_DIR / "a") == reference
