"""Vector ports, parameters, state serialisation and ModelStructure, without building an FMU."""

import numpy as np
import pytest
from pythonfmu import Fmi2Causality

from rebcosim.fmus.modelstructure import rewrite_model_structure
from rebcosim.fmus.peec_fmu import PeecFmu, parse_field_table
from rebcosim.fmus.ports import Parameter, state_from_bytes, state_to_bytes
from rebcosim.fmus.sph_fmu import SphFmu


def _slave(cls=PeecFmu, shape=(3, 4)):
    return cls(instance_name="test", resources=None, grid_shape=shape)


def test_vector_ports_are_structured_contiguous_and_one_based():
    slave = _slave()
    n = 12
    for port in ("theta", "Fx", "Fy", "Fz", "kmag", "I"):
        vrs = [slave.vars[vr].value_reference for vr in slave.ports[port].vrs]
        names = [slave.vars[vr].name for vr in slave.ports[port].vrs]
        assert names == [f"{port}[{k}]" for k in range(1, n + 1)]  # docs/design.md §3.1: 1-based structured names
        assert np.all(np.diff(vrs) == 1)  # contiguous value references (docs/theory/coupling.md §5.1)


def test_get_real_returns_a_list_and_set_real_is_vectorised():
    slave = _slave()
    vrs = list(slave.ports["theta"].vrs)
    values = np.linspace(-0.1, 0.1, len(vrs))
    slave.set_real(vrs, values.tolist())
    out = slave.get_real(vrs)
    assert isinstance(out, list)  # the C++ side calls PyList_GetItem (docs/theory/coupling.md §5.1)
    assert out == values.tolist()  # bit-exact: the store is float64 like fmi2Real
    # the explicit getters and setters of each scalar see the same store
    assert slave.vars[vrs[3]].getter() == values[3]


def test_setting_an_input_marks_feedthrough_outputs_for_recomputation():
    slave = _slave()
    calls = []
    slave.model = object()  # any model: compute_outputs is replaced below
    slave.compute_outputs = lambda: calls.append(slave.view("theta").copy())
    slave.set_real(list(slave.ports["theta"].vrs), [0.5] * 12)
    slave.get_real(list(slave.ports["Fz"].vrs))
    slave.get_real(list(slave.ports["Fz"].vrs))
    assert len(calls) == 1 and np.all(calls[0] == 0.5)  # computed once, from the θ set last


def test_sph_outputs_have_no_feedthrough():
    slave = _slave(SphFmu)
    assert not slave.has_feedthrough  # θ has no feedthrough (docs/theory/coupling.md §2.6)
    for name in ("theta", "ux", "strain_energy"):
        var = slave.vars[slave.ports[name].vr0]
        assert var.causality == Fmi2Causality.output and var.initial.name == "exact"


def test_parameter_errors_name_the_parameter():
    spec = Parameter("field_rate", "real", 1.0, "T/s", "ramp rate", domain="positive")
    with pytest.raises(ValueError, match=r"parameter field_rate = -1.0: must be > 0 \[T/s\]"):
        spec.coerce(-1.0)
    with pytest.raises(ValueError, match="parameter field_rate = 'fast'"):
        spec.coerce("fast")
    choice = Parameter("input_hold", "string", "zoh", "-", "hold", choices=("zoh", "interpolate"))
    with pytest.raises(ValueError, match="must be one of zoh, interpolate"):
        choice.coerce("foh")
    with pytest.raises(ValueError, match="field_table"):
        parse_field_table("0-0, 1-2")


def test_state_bytes_round_trip_bit_identical():
    rng = np.random.default_rng(1)
    state = {
        "format": 1,
        "real": rng.standard_normal(50),
        "other": {"input_hold": "zoh", "self_field": True, "max_newton": 50},
        "slave": {"t": 0.1 + 0.2, "model": {"x": rng.standard_normal((4, 3)), "i": np.arange(3)}, "none": None},
    }
    back = state_from_bytes(state_to_bytes(state))
    assert back["real"].tobytes() == state["real"].tobytes()
    assert back["slave"]["model"]["x"].tobytes() == state["slave"]["model"]["x"].tobytes()
    assert back["slave"]["model"]["i"].dtype == np.int64
    assert back["slave"]["t"] == 0.1 + 0.2 and back["slave"]["none"] is None
    assert back["other"] == state["other"]


def test_model_structure_lists_calculated_outputs_as_initial_unknowns():
    slave = _slave()
    xml = slave.to_xml()
    from xml.etree import ElementTree as ET

    text = rewrite_model_structure(ET.tostring(xml), slave.output_dependencies_by_name())
    root = ET.fromstring(text)
    variables = root.find("ModelVariables").findall("ScalarVariable")
    outputs = [i + 1 for i, v in enumerate(variables) if v.get("causality") == "output"]
    calculated = [i + 1 for i, v in enumerate(variables) if v.get("causality") == "output" and v.get("initial") is None]
    listed = [int(u.get("index")) for u in root.find("ModelStructure/Outputs")]
    initial = [int(u.get("index")) for u in root.find("ModelStructure/InitialUnknowns")]
    assert listed == outputs and initial == calculated  # FMI 2.0 spec §2.2.8
    by_index = {int(u.get("index")): u.get("dependencies") for u in root.find("ModelStructure/Outputs")}
    state_output = next(i + 1 for i, v in enumerate(variables) if v.get("name") == "I[1]")
    assert by_index[state_output] == ""  # a state output depends on no input


def test_non_contiguous_and_reversed_value_references_are_honoured():
    slave = _slave()
    vrs = list(slave.ports["theta"].vrs)
    slave.set_real(vrs[::-1], [float(k) for k in range(12)])  # reversed: not the contiguous fast path
    assert slave.get_real(vrs) == [float(k) for k in range(11, -1, -1)]
    slave.set_real(vrs[::2], [1.0] * 6)  # a stride
    assert slave.get_real(vrs)[::2] == [1.0] * 6
    assert slave.get_real([vrs[3], vrs[0]]) == [slave.real[vrs[3]], slave.real[vrs[0]]]
