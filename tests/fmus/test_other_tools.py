"""The FMUs under other FMI hosts: libcosim (libcosimpy) and ecos (ecospy), alone and coupled.

All three hosts run deterministic fixed-step ZOH Jacobi, so each trajectory must equal the plain fmpy loop of
tests/fmus/cross_tools.py to 1e-12 relative (issue 6); the bound is round-off, the code paths are the same.
libcosim's observer samples outputs right after the steps; ecos's ``get_real`` reads them after the exchange,
when PEEC's feedthrough F already sees the new θ, so each is compared with the plain loop's matching sample.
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
    """PEEC F → SPH F, SPH θ → PEEC θ: the coupling contract of DESIGN.md §3, 4N connections."""
    units = {"peec": (peec, peec_parameters), "sph": (sph, {})}
    connections = [("peec", f"F{a}[{k}]", "sph", f"F{a}[{k}]") for a in "xyz" for k in range(1, N + 1)]
    connections += [("sph", f"theta[{k}]", "peec", f"theta[{k}]") for k in range(1, N + 1)]
    record = [("sph", f"theta[{k}]") for k in range(101, 351, 7)] + [("peec", f"Fz[{k}]") for k in (1, 10, 226)]
    record += [("sph", "strain_energy"), ("sph", "external_work"), ("peec", "magnetic_energy"), ("peec", "I[77]")]
    return units, connections, {}, record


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
def test_peec_alone_under_libcosim_and_ecos(peec_fmu_10x45, peec_parameters):
    units = {"peec": (peec_fmu_10x45, peec_parameters)}
    inputs = {"peec": {f"theta[{k}]": 1e-3 * k / N for k in range(1, N + 1)}}
    record = [("peec", f"Fz[{k}]") for k in (1, 3, 225, 450)] + [("peec", "magnetic_energy"), ("peec", "torque")]
    before, after = cross_tools.run_plain(units, [], inputs, record, H, 3)
    assert np.abs(before[("peec", "Fz[3]")]).max() > 0
    _assert_equal_trajectories(_isolated("run_libcosim", units, [], inputs, record, H, 3), before)
    _assert_equal_trajectories(_isolated("run_ecos", units, [], inputs, record, H, 3), after)


def test_sph_alone_under_libcosim_and_ecos(sph_fmu_10x45):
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


def test_coupled_pair_under_ecos_equals_the_plain_jacobi_loop(coupled_reference):
    system, (_, after) = coupled_reference
    _assert_equal_trajectories(_isolated("run_ecos", *system, H, 3), after)
