"""Unit: raw ctypes ports over FMU2Slave, status → exceptions, and one FMU through the master vs fmpy."""

import numpy as np
import pytest
from fmpy import simulate_fmu

from rebcosim.master.config import SchemeConfig, StepConfig
from rebcosim.master.cosim import CoSimulation
from rebcosim.master.errors import ConfigError, StepRejected, UnitError
from rebcosim.master.units import Unit, group_structured

PARAMS = {"m": 2.0, "c": 3.0, "d": 0.1, "x0": 1.0, "v0": 0.3}


def test_single_fmu_matches_fmpy_simulate_fmu(test_fmus):
    """Same FMU, same step: fmpy's simulate_fmu and the master take the same doStep sizes, so the trajectories
    agree bit for bit (the master's fixed grid is t₀ + k·H like fmpy's)."""
    H, T = 0.01, 1.0
    ref = simulate_fmu(str(test_fmus["mass"]), stop_time=T, output_interval=H, start_values=PARAMS, output=["x", "v"])
    sim = CoSimulation({"m": Unit("m", test_fmus["mass"], PARAMS)}, [], SchemeConfig(), StepConfig(H=H))
    sim.initialize(0.0, T)
    rows = [(sim.t, float(sim.outputs()["m.x"]), float(sim.outputs()["m.v"]))]
    while sim.t < T:
        sim.advance()
        o = sim.outputs()
        rows.append((sim.t, float(o["m.x"]), float(o["m.v"])))
    sim.terminate()
    ours = np.array(rows)
    assert ours.shape[0] == ref.shape[0] == 101
    assert np.array_equal(ours[:, 0], ref["time"])
    assert np.array_equal(ours[:, 1], ref["x"])
    assert np.array_equal(ours[:, 2], ref["v"])


@pytest.fixture
def mass(test_fmus):
    unit = Unit(
        "mech", test_fmus["mass"], {**PARAMS, "discard_start": 0.5, "discard_stop": 0.6, "discard_max_step": 0.01}
    )
    unit.instantiate(0.0, 1.0)
    yield unit
    unit.terminate()


def test_port_roundtrip_and_outputs(mass):
    port_in = mass.port(["F"])
    mass.set(port_in, np.array([2.5]))
    assert mass.get_value("F") == 2.5
    out = mass.port(["x", "v"])
    values = mass.get(out)
    assert values is out.buffer
    assert values.tolist() == [1.0, 0.3]  # x0, v0 exactly


def test_discard_becomes_step_rejected_naming_the_unit(mass):
    mass.step(0.0, 0.5)
    with pytest.raises(StepRejected, match=r"unit 'mech': fmi2DoStep returned fmi2Discard") as info:
        mass.step(0.5, 0.05)
    assert (info.value.t, info.value.H, info.value.retryable) == (0.5, 0.05, True)
    mass.step(0.5, 0.01)  # a short enough step is taken


def test_failures_become_unit_errors(mass):
    # the FMU's setter raises; pythonfmu reports fmi2Fatal, after which the instance is not called again
    with pytest.raises(UnitError, match=r"unit 'mech': fmi2SetString\(input_hold\) returned fmi2Fatal") as info:
        mass.set_value("input_hold", "cubic")
    assert info.value.status == 4 and not info.value.retryable
    with pytest.raises(ConfigError, match="unit 'mech' has no variable 'y'"):
        mass.port(["y"])
    with pytest.raises(ConfigError, match="a String port \\(input_hold…\\) needs the coupling's StringTable"):
        mass.port(["input_hold"])  # a String travels as its code in the coupling's table (master/strings.py)


def test_bad_construction(test_fmus, tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        Unit("u", tmp_path / "missing.fmu")
    with pytest.raises(ConfigError, match="parameter 'mass' is not a variable"):
        Unit("u", test_fmus["mass"], {"mass": 1.0})


def test_feedthrough_from_model_structure(test_fmus):
    assert Unit("a", test_fmus["mass"]).feedthrough()["x"] == set()
    assert Unit("b", test_fmus["coupled"]).feedthrough()["F"] == {"x1", "v1"}


def test_group_structured_orders_by_index():
    assert group_structured(["F[10]", "F[2]", "F[1]"]) == {"F": ["F[1]", "F[2]", "F[10]"]}
