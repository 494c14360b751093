"""CoSimulation: checkpoint/restore, observers, outputs, and set-up errors that name the problem."""

import numpy as np
import pytest

from rebcosim.master.checkpoint import from_bytes, to_bytes
from rebcosim.master.config import AccelerationConfig, Connection, SchemeConfig, StepConfig
from rebcosim.master.cosim import CoSimulation
from rebcosim.master.errors import ConfigError
from rebcosim.master.oscillator_units.oscillator import BOND, CONNECTIONS, oscillator, state
from rebcosim.master.units import Unit

ITERATED = {
    "kind": "gauss_seidel",
    "hold": "interpolate",
    "iteration": "tolerance",
    "max_iterations": 20,
    "acceleration": "iqn_ils",
    "acc_kw": {"reuse": 2},
    "tol": 1e-10,
}


@pytest.mark.parametrize(
    "config",
    [ITERATED, {"kind": "jacobi", "hold": "extrapolate"}, {"kind": "gauss_seidel", "acceleration": "none"}],
)
def test_checkpoint_resume_is_bit_identical(test_fmus, config):
    """Run to T; separately run to T/2, checkpoint (to the data-only bytes of a checkpoint file), resume in a new
    CoSimulation: same bits (FMU states, coupling history and IQN-ILS columns are all in the checkpoint)."""
    T, H = 0.4, 0.01
    reference = oscillator(test_fmus, H=H, **config)
    reference.initialize(0.0, T)
    reference.run()
    z_ref, records_ref = state(reference), reference.records
    reference.terminate()

    first = oscillator(test_fmus, H=H, **config)
    first.initialize(0.0, T)
    first.run(T / 2)
    blob = to_bytes(first.checkpoint())
    first.terminate()
    resumed = oscillator(test_fmus, H=H, **config)
    resumed.initialize(0.0, T)
    resumed.restore(from_bytes(blob))
    resumed.run()
    z_res = state(resumed)
    resumed.terminate()
    assert np.array_equal(z_res, z_ref)
    assert [r.iterations for r in resumed.records] == [r.iterations for r in records_ref[-len(resumed.records) :]]


def test_the_step_records_kept_in_memory_are_bounded(test_fmus, monkeypatch):
    # a long run must not grow the driver's memory with every step (the recorder has every step on disk)
    from rebcosim.master import cosim

    monkeypatch.setattr(cosim, "RECORDS_KEPT", 4)
    sim = oscillator(test_fmus, H=0.01, kind="gauss_seidel")
    sim.initialize(0.0, 0.5)
    lengths = []
    for _ in range(50):
        sim.advance()
        lengths.append(len(sim.records))
    sim.terminate()
    assert max(lengths) == 8 and lengths[-1] >= 4  # between RECORDS_KEPT and twice as many
    assert [r.t for r in sim.records] == pytest.approx([0.01 * k for k in range(51 - lengths[-1], 51)], rel=1e-12)


class Probe:
    def __init__(self):
        self.calls = []

    def on_start(self, sim):
        self.calls.append(("start", sim.t))

    def on_step(self, sim, record):
        self.calls.append(("step", record.t))

    def on_end(self, sim):
        self.calls.append(("end", sim.t))


def test_observers_and_step_records(test_fmus):
    sim = oscillator(
        test_fmus, kind="gauss_seidel", H=0.1, bonds=(BOND,), **{"iteration": "fixed", "max_iterations": 2}
    )
    probe = Probe()
    sim.observers.append(probe)
    sim.initialize(0.0, 0.3)
    sim.run()
    sim.terminate()
    assert [c[0] for c in probe.calls] == ["start", "step", "step", "step", "end"]
    assert probe.calls[-1][1] == 0.3
    record = sim.records[-1]
    assert record.iterations == 2 and len(record.residuals) == 2
    assert set(record.wall_units) == {"s1", "s2"} and record.wall_master > 0
    assert set(record.energy_ports) == {"s2.F|F", "s2.F|x"}
    assert record.energy_residual == pytest.approx(sum(record.energy_ports.values()), rel=1e-15, abs=0)


def test_outputs_group_vectors_and_scalars(test_fmus):
    sim = oscillator(test_fmus, H=0.1)
    sim.initialize(0.0, 1.0)
    out = sim.outputs()
    sim.terminate()
    assert set(out) == {f"s1.{n}" for n in ("x", "v", "energy", "dissipation")} | {
        f"s2.{n}" for n in ("x", "v", "F", "energy", "dissipation")
    }
    assert out["s2.F"] == pytest.approx(10.0 * (-0.5 - 1.0))  # F = c_k (x2 − x1) at t0 (oscillator defaults)


def test_configuration_errors_name_the_problem(test_fmus):
    units = lambda: {"s1": Unit("s1", test_fmus["mass"]), "s2": Unit("s2", test_fmus["coupled"])}  # noqa: E731
    step = StepConfig(H=0.01)
    cases = [
        ([Connection("s2", ("F",), "s3", ("F",))], SchemeConfig(), "no unit named 's3'"),
        ([Connection("s2", ("G",), "s1", ("F",))], SchemeConfig(), "unit 's2' has no variable 'G'"),
        ([Connection("s1", ("x",), "s2", ("F",))], SchemeConfig(), "s2.F has causality 'output', expected 'input'"),
        (CONNECTIONS + [Connection("s2", ("x",), "s1", ("F",))], SchemeConfig(), "input s1.F is already fed"),
        (CONNECTIONS, SchemeConfig(kind="gauss_seidel", order=("s1",)), "must list each unit once"),
    ]
    for connections, scheme, message in cases:
        with pytest.raises(ConfigError, match=message):
            CoSimulation(units(), connections, scheme, step)
    with pytest.raises(ConfigError, match="scheme.hold = 'interpolate' with a non-iterative Jacobi"):
        SchemeConfig(kind="jacobi", hold="interpolate")
    with pytest.raises(ConfigError, match="needs iteration"):
        SchemeConfig(iteration="none", acceleration=AccelerationConfig(kind="aitken"))


def test_algebraic_loop_is_refused(test_fmus):
    """Two feedthrough units feeding each other form an algebraic loop, which the master refuses at set-up."""
    units = {"a": Unit("a", test_fmus["algebraic"]), "b": Unit("b", test_fmus["algebraic"])}
    conns = [Connection("a", ("F",), "b", ("theta",)), Connection("b", ("F",), "a", ("theta",))]
    with pytest.raises(ConfigError, match="algebraic loop across units a, b"):
        CoSimulation(units, conns, SchemeConfig(), StepConfig(H=0.1))
