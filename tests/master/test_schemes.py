"""Coupling graph and schemes: flat layout, feedthrough order, primary (accelerated) data, input_hold modes."""

import numpy as np
import pytest

from rebcosim.master.config import Connection, SchemeConfig
from rebcosim.master.oscillator_units.oscillator import CONNECTIONS
from rebcosim.master.schemes import BondRecord, CouplingGraph, energy_residuals, make_scheme
from rebcosim.master.units import Unit


@pytest.fixture
def graph(test_fmus):
    units = {"s1": Unit("s1", test_fmus["mass"]), "s2": Unit("s2", test_fmus["coupled"])}
    return CouplingGraph(units, CONNECTIONS)


def test_flat_layout_and_feedthrough(graph):
    assert graph.size == 3 and graph.slices == [slice(0, 1), slice(1, 3)]
    assert graph.feedthrough == {"s1": False, "s2": True}  # F = c_k (x2 − x1) depends on the input x1
    assert graph.feedthrough_order == ["s2"]


@pytest.mark.parametrize(
    "config, primary, modes",
    [
        (SchemeConfig(kind="jacobi"), [0, 1], {"s1": "zoh", "s2": "zoh"}),
        (SchemeConfig(kind="gauss_seidel", order=("s1", "s2")), [0], {"s1": "zoh", "s2": "zoh"}),
        (SchemeConfig(kind="gauss_seidel", order=("s2", "s1")), [1], {"s1": "zoh", "s2": "zoh"}),
        # GS with interpolation: the successor ramps (fresh x1); the first unit holds the fed-back F
        (
            SchemeConfig(kind="gauss_seidel", order=("s1", "s2"), hold="interpolate"),
            [0],
            {"s1": "zoh", "s2": "interpolate"},
        ),
        (
            SchemeConfig(kind="jacobi", hold="interpolate", iteration="tolerance", max_iterations=5),
            [0, 1],
            {"s1": "interpolate", "s2": "interpolate"},
        ),
        (SchemeConfig(kind="jacobi", hold="extrapolate"), [0, 1], {"s1": "interpolate", "s2": "interpolate"}),
    ],
)
def test_primary_data_and_unit_modes(graph, config, primary, modes):
    scheme = make_scheme(graph, config)
    assert scheme.primary == primary
    assert scheme.unit_modes() == modes


def test_gauss_seidel_primary_is_the_fed_back_slice(graph):
    scheme = make_scheme(graph, SchemeConfig(kind="gauss_seidel", order=("s1", "s2")))
    assert scheme.primary_index == slice(0, 1) and scheme.primary_size == 1  # only F goes back to s1


def test_energy_residual_of_gs_new_value_hold():
    """GS holds the *new* x: the start jump gives δE_x = +½ c_k Δx₁ Δx₂ for a linear spring
    (docs/theory/coupling.md §3).
    Spring F = c_k (x₂ − x₁): c_k = 10, x₁: 0 → 0.1, x₂: 0.5 → 0.6, so Fₙ = 5, Fₙ₊₁ = 5, F′⁰ = c_k(0.5 − 0.1) = 4."""
    a = np.array
    ck, x1n, x1, x2n, x2 = 10.0, 0.0, 0.1, 0.5, 0.6
    Fn, Fnew, Fp0 = ck * (x2n - x1n), ck * (x2 - x1), ck * (x2n - x1)
    Fp1 = ck * (x2 - x1)  # after S2's step, still at the new x1
    record = BondRecord((a([Fn]), a([Fn])), (a([x1]), a([x1])), [a([Fn]), a([Fp0]), a([Fp1])], a([x1n]))
    _, dE_x = energy_residuals(record, a([Fn]), a([Fnew]), a([x1n]), a([x1]))
    assert dE_x == pytest.approx(0.5 * ck * (x1 - x1n) * (x2 - x2n), rel=1e-12)


def test_unknown_bond_port(graph):
    from rebcosim.master.config import PowerBond
    from rebcosim.master.errors import ConfigError

    with pytest.raises(ConfigError, match="power bond port 's2.G'"):
        make_scheme(graph, SchemeConfig(bonds=(PowerBond("s2.G", "s1.x"),)))
    with pytest.raises(ConfigError, match="the force must go B → A"):
        make_scheme(graph, SchemeConfig(bonds=(PowerBond("s2.F", "s2.F"),)))  # both ports run s2 → s1
    with pytest.raises(ConfigError, match="connection s1.x → s2.x1: 1 source variable"):
        Connection("s1", ("x",), "s2", ("x1", "v1"))


# -- read order (SchemeConfig.read_order) --------------------------------------------------------------------
def _two_units(test_fmus, kinds, connections, read_order, iteration="none", H=0.01):
    from rebcosim.master.config import StepConfig
    from rebcosim.master.cosim import CoSimulation

    params = {
        "mass": {"m": 1.0, "c": 1.0, "d": 0.02, "x0": 1.0, "v0": 0.3},
        "coupled": {"m": 1.0, "c": 1.0, "d": 0.02, "ck": 10.0, "dk": 0.0, "x0": -0.5, "v0": 0.1},
    }
    units = {name: Unit(name, test_fmus[kind], dict(params[kind])) for name, kind in kinds.items()}
    if len(kinds) == 2 and kinds["s1"] == kinds["s2"] == "mass":
        units["s2"].parameters["x0"] = -0.5
    scheme = SchemeConfig(
        kind="jacobi",
        read_order=read_order,
        iteration=iteration,
        max_iterations=1 if iteration == "none" else 3,
    )
    return CoSimulation(units, connections, scheme, StepConfig(H=H))


def _run(sim, steps):
    sim.initialize(0.0, 1.0)
    rows = []
    for _ in range(steps):
        sim.advance()
        rows.append(np.concatenate([sim.state.current, [float(v) for v in sim.outputs().values() if v.ndim == 0]]))
    sim.terminate()
    return np.array(rows)


def test_outputs_first_passes_the_feedthrough_force_at_the_old_displacement(test_fmus):
    """Oscillator S2: F = c_k(x₂ − x₁) (docs/theory/coupling.md §1). After step 1 both orders have stepped from the same
    inputs; inputs_first passes F = c_k(x₂¹ − x₁¹), outputs_first (libcosim's order) F = c_k(x₂¹ − x₁⁰)."""
    kinds = {"s1": "mass", "s2": "coupled"}
    ck, x1_0 = 10.0, 1.0  # the parameters of _two_units
    values = {}
    for order in ("inputs_first", "outputs_first"):
        sim = _two_units(test_fmus, kinds, CONNECTIONS, order)
        sim.initialize(0.0, 1.0)
        sim.advance()
        out = sim.outputs()
        values[order] = (sim.coupling_values()["s2.F → s1.F"][0], float(out["s1.x"]), float(out["s2.x"]))
        sim.terminate()
    (f_in, x1_in, x2_in), (f_out, x1_out, x2_out) = values["inputs_first"], values["outputs_first"]
    assert (x1_in, x2_in) == (x1_out, x2_out)  # step 1 is the same in both orders: same inputs, same doStep
    assert f_in == pytest.approx(ck * (x2_in - x1_in), rel=1e-14, abs=1e-15)  # the unit's own arithmetic
    assert f_out == pytest.approx(ck * (x2_out - x1_0), rel=1e-14, abs=1e-15)
    assert abs(f_in - f_out) == pytest.approx(ck * abs(x1_in - x1_0), rel=1e-12)  # ≠ 0: x₁ moved in the step


def test_read_orders_differ_only_with_direct_feedthrough(test_fmus):
    """Two masses coupled x → F both ways have no feedthrough: the orders give bit-identical trajectories. With
    the oscillator's feedthrough unit the outputs_first trajectory lags and differs from step 2 on."""
    masses = {"s1": "mass", "s2": "mass"}
    wiring = [Connection("s1", ("x",), "s2", ("F",)), Connection("s2", ("x",), "s1", ("F",))]
    a = _run(_two_units(test_fmus, masses, wiring, "inputs_first"), 20)
    b = _run(_two_units(test_fmus, masses, wiring, "outputs_first"), 20)
    assert np.abs(a).max() > 0.1 and a.tobytes() == b.tobytes()

    oscillator = {"s1": "mass", "s2": "coupled"}
    a = _run(_two_units(test_fmus, oscillator, CONNECTIONS, "inputs_first"), 20)
    b = _run(_two_units(test_fmus, oscillator, CONNECTIONS, "outputs_first"), 20)
    assert np.abs(a[:, 0] - b[:, 0]).max() > 1e-3  # F differs by c_k·Δx₁ ≈ 10·0.003 per step


def test_read_orders_agree_in_an_iterated_pass(test_fmus):
    """With iteration every input is the iterate, set before the steps: nothing is read again, so the orders agree."""
    oscillator = {"s1": "mass", "s2": "coupled"}
    a = _run(_two_units(test_fmus, oscillator, CONNECTIONS, "inputs_first", iteration="fixed"), 10)
    b = _run(_two_units(test_fmus, oscillator, CONNECTIONS, "outputs_first", iteration="fixed"), 10)
    assert a.tobytes() == b.tobytes()


def test_read_order_is_validated():
    from rebcosim.master.config import PowerBond
    from rebcosim.master.errors import ConfigError

    with pytest.raises(ConfigError, match="scheme.read_order = 'last': must be one of 'inputs_first', 'outputs_f"):
        SchemeConfig(read_order="last")
    with pytest.raises(ConfigError, match="read_order = 'outputs_first' with power bonds"):
        SchemeConfig(read_order="outputs_first", bonds=(PowerBond("s2.F", "s1.x"),))
