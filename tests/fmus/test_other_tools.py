"""The FMUs under other FMI hosts: libcosim (libcosimpy) and ecos (ecospy), alone and coupled.

All hosts run deterministic fixed-step ZOH Jacobi, so each trajectory must equal the plain fmpy loop of
tests/fmus/cross_tools.py, and our master with ``scheme.read_order = "outputs_first"`` (libcosim's and ecos's
order: all outputs are read before any input is set), to 1e-12 relative (issue 6); the bound is round-off, the
code paths are the same. libcosim's observer samples outputs right after the steps; ecos's ``get_real`` reads
them after the exchange, when PEEC's feedthrough F already sees the new θ, so each is compared with the
matching sample.
"""

import importlib.util
import pathlib

import numpy as np
import pytest

from rebcosim.master.testing.isolated import call_isolated

CROSS_TOOLS = pathlib.Path(__file__).with_name("cross_tools.py")
_spec = importlib.util.spec_from_file_location("cross_tools", CROSS_TOOLS)
cross_tools = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(cross_tools)

N = 450
H = 1.0  # [s]; whole seconds are exact in libcosim's integer nanoseconds and in binary
RTOL = 1e-12  # round-off: every host calls the same FMU functions with the same doubles

pytestmark = pytest.mark.slow


def _isolated(host: str, *args):
    """Run a cross_tools host in a child process: libcosim's and ecos's C++ teardown of pythonfmu slaves can crash
    the interpreter at exit after the run succeeded (master/testing/isolated.py)."""
    return call_isolated(str(CROSS_TOOLS), host, *args)


def _coupled(peec, sph, peec_parameters):
    """PEEC F → SPH F, SPH θ → PEEC θ: the coupling contract of docs/design.md §3.2, 4N connections."""
    units = {"peec": (peec, peec_parameters), "sph": (sph, {})}
    connections = [("peec", f"F{a}[{k}]", "sph", f"F{a}[{k}]") for a in "xyz" for k in range(1, N + 1)]
    connections += [("sph", f"theta[{k}]", "peec", f"theta[{k}]") for k in range(1, N + 1)]
    record = [("sph", f"theta[{k}]") for k in range(101, 351, 7)] + [("peec", f"Fz[{k}]") for k in (1, 10, 226)]
    record += [("sph", "strain_energy"), ("sph", "external_work"), ("peec", "magnetic_energy"), ("peec", "I[77]")]
    return units, connections, {}, record


def _tiny_coupled(peec, sph, peec_parameters, n=36):
    """The coupling contract on the 4 × 9 grid (n = 36 cells): every F and θ connected, all of them recorded."""
    units = {"peec": (peec, peec_parameters), "sph": (sph, {})}
    connections = [("peec", f"F{a}[{k}]", "sph", f"F{a}[{k}]") for a in "xyz" for k in range(1, n + 1)]
    connections += [("sph", f"theta[{k}]", "peec", f"theta[{k}]") for k in range(1, n + 1)]
    record = [("sph", f"theta[{k}]") for k in range(1, n + 1)] + [("peec", f"Fz[{k}]") for k in range(1, n + 1)]
    record += [("sph", "strain_energy"), ("sph", "external_work"), ("peec", "magnetic_energy"), ("peec", "I[14]")]
    return units, connections, record


def _assert_equal_trajectories(got, ref):
    for key, values in ref.items():
        scale = max(np.abs(values).max(), 1e-300)
        assert np.abs(got[key] - values).max() <= RTOL * scale, (key, got[key], values)


@pytest.fixture(scope="module")
def coupled_reference(peec_fmu_10x45, sph_fmu_10x45, peec_parameters):
    system = _coupled(peec_fmu_10x45, sph_fmu_10x45, peec_parameters)
    ref = cross_tools.run_plain(*system, H, 3)
    assert np.abs(ref[0][("sph", "theta[234]")]).max() > 0  # the loop is closed: PEEC forces twist the shell
    return system, ref


@pytest.mark.ci
def test_peec_alone_under_libcosim_and_ecos(ecospy_loads, peec_fmu_10x45, peec_parameters):
    units = {"peec": (peec_fmu_10x45, peec_parameters)}
    inputs = {"peec": {f"theta[{k}]": 1e-3 * k / N for k in range(1, N + 1)}}
    record = [("peec", f"Fz[{k}]") for k in (1, 3, 225, 450)] + [("peec", "magnetic_energy"), ("peec", "torque")]
    before, after = cross_tools.run_plain(units, [], inputs, record, H, 3)
    assert np.abs(before[("peec", "Fz[3]")]).max() > 0
    _assert_equal_trajectories(_isolated("run_libcosim", units, [], inputs, record, H, 3), before)
    _assert_equal_trajectories(_isolated("run_ecos", units, [], inputs, record, H, 3), after)


def test_sph_alone_under_libcosim_and_ecos(ecospy_loads, sph_fmu_10x45):
    units = {"sph": (sph_fmu_10x45, {})}
    load = {f"Fz[{k}]": (2e-4 if (k - 1) % 10 == 9 else -2e-4 if (k - 1) % 10 == 0 else 0.0)
            for k in range(101, 351)}  # opposite edge loads on the free span: a twist  # fmt: skip
    inputs = {"sph": load}
    record = [("sph", f"theta[{k}]") for k in (5, 225, 226)] + [("sph", "strain_energy")]
    before, after = cross_tools.run_plain(units, [], inputs, record, H, 1)
    assert np.abs(before[("sph", "theta[225]")]).max() > 0
    _assert_equal_trajectories(_isolated("run_libcosim", units, [], inputs, record, H, 1), before)
    _assert_equal_trajectories(_isolated("run_ecos", units, [], inputs, record, H, 1), after)


@pytest.mark.ci
def test_coupled_pair_under_libcosim_equals_the_plain_jacobi_loop(coupled_reference):
    system, (before, _) = coupled_reference
    _assert_equal_trajectories(_isolated("run_libcosim", *system, H, 3), before)


def test_coupled_pair_under_ecos_equals_the_plain_jacobi_loop(ecospy_loads, coupled_reference):
    system, (_, after) = coupled_reference
    _assert_equal_trajectories(_isolated("run_ecos", *system, H, 3), after)


@pytest.mark.ci
def test_coupled_pair_under_libcosim_and_ecos_equals_our_master_in_their_read_order(
    ecospy_loads, tiny_pair_fmus, peec_parameters
):
    """Issue 6: the pair under libcosim and ecos equals our master's Jacobi-ZOH run with the same step to 1e-12.

    Four steps: θ first moves in step 2 (the forces of step 1 reach the shell), and in step 3 the read orders
    part — PEEC's F is read at θ₂ (inputs_first) or at θ₁ (outputs_first) — so step 4 shows it in θ.
    """
    units, connections, record = _tiny_coupled(*tiny_pair_fmus, peec_parameters)
    steps = 4
    ours = cross_tools.run_master(units, connections, record, H, steps, "outputs_first")
    theta = np.array([ours[("sph", f"theta[{k}]")] for k in range(1, 37)])
    assert np.abs(theta[:, -1]).max() > 1e-6  # the loop is closed: PEEC's forces twist the shell
    _assert_equal_trajectories(_isolated("run_libcosim", units, connections, {}, record, H, steps), ours)
    # ecos samples after its exchange: PEEC's feedthrough F is then read at θₙ₊₁; compare everything else
    after_exchange = {key for key in record if key[0] == "peec" and key[1].startswith("F")}
    ecos = _isolated("run_ecos", units, connections, {}, record, H, steps)
    _assert_equal_trajectories(ecos, {key: v for key, v in ours.items() if key not in after_exchange})

    # our default order reads F after θₙ₊₁ is set: a different (one delay less) trajectory, far above round-off
    default = cross_tools.run_master(units, connections, record, H, steps, "inputs_first")
    scale = np.abs(theta).max()
    worst = max(np.abs(default[("sph", f"theta[{k}]")] - ours[("sph", f"theta[{k}]")]).max() for k in range(1, 37))
    assert worst > 1e6 * RTOL * scale
