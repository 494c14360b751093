"""Coupling graph and schemes: flat layout, feedthrough order, primary (accelerated) data, input_hold modes."""

import numpy as np
import pytest

from rebcosim.master.config import Connection, SchemeConfig
from rebcosim.master.schemes import BondRecord, CouplingGraph, energy_residuals, make_scheme
from rebcosim.master.testing.oscillator import CONNECTIONS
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
    """GS holds the *new* x: the start jump gives δE_x = +½ c_k Δx₁ Δx₂ for a linear spring (cosim_master.md §2.3).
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
