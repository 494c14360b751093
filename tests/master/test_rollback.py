"""FMU-state rollback (cosim_master.md §3, pitfalls 2 and 4; §5 item 8)."""

import numpy as np
import pytest

from rebcosim.master.testing.isolated import call_isolated
from rebcosim.master.testing.leaks import STATM
from rebcosim.master.units import Unit


@pytest.fixture
def coupled(test_fmus):
    unit = Unit("s2", test_fmus["coupled"], {"ck": 10.0, "d": 0.1, "x0": 0.5, "v0": -0.2})
    unit.instantiate(0.0, 10.0)
    yield unit
    unit.terminate()


def test_rollback_is_bit_identical(coupled):
    """get state, step, set state, step again: the same bits (pitfall 4)."""
    inputs = coupled.port(["x1", "v1"])
    outputs = coupled.port(["x", "v", "F", "energy", "dissipation"])
    coupled.set(inputs, np.array([0.1, 0.3]))
    coupled.step(0.0, 0.01)
    before = coupled.get(outputs).copy()
    state = coupled.get_state()
    coupled.set(inputs, np.array([0.2, -0.1]))
    coupled.step(0.01, 0.01)
    first = coupled.get(outputs).copy()
    coupled.set_state(state)
    assert np.array_equal(coupled.get(outputs), before)  # inputs are part of the state, so F is too
    coupled.set(inputs, np.array([0.2, -0.1]))
    coupled.step(0.01, 0.01)
    coupled.free_state(state)
    assert np.array_equal(coupled.get(outputs), first)
    assert not np.array_equal(first, before)  # the step did change something


def test_serialised_state_restores_bit_identically(coupled):
    outputs = coupled.port(["x", "v", "F", "energy", "dissipation"])
    coupled.step(0.0, 0.02)
    state = coupled.get_state()
    data = coupled.serialize_state(state)
    coupled.free_state(state)
    reference = coupled.get(outputs).copy()
    coupled.step(0.02, 0.02)
    restored = coupled.deserialize_state(data)
    coupled.set_state(restored)
    coupled.free_state(restored)
    assert np.array_equal(coupled.get(outputs), reference)


@pytest.mark.skipif(not STATM.exists(), reason="needs Linux /proc/self/statm")
def test_fresh_get_free_pairs_do_not_grow_the_process(test_fmus):
    """10 000 get/free pairs leave RSS flat (pitfall 2). The positive control reuses one handle, as libcosim's
    overwrite path does, and must leak: each leaked state (a dict of three numpy arrays) holds ≳ 0.5 kB, so 10 000
    of them are ≳ 5 MB, while the fresh pairs must stay below 2 MB (allocator noise). Measured in a fresh process
    (master/testing/leaks.py): in a long session leaked states can fill pages freed by earlier tests."""
    growth = call_isolated(
        "rebcosim.master.testing.leaks",
        "state_pair_growth",
        str(test_fmus["coupled"]),
        {"ck": 10.0, "d": 0.1, "x0": 0.5, "v0": -0.2},
    )
    print(f"RSS growth: fresh pairs {growth['fresh']:.2f} MB, reused handle {growth['reused']:.2f} MB")
    assert growth["fresh"] < 2.0, f"fresh get/free pairs grew RSS by {growth['fresh']:.1f} MB"
    assert growth["reused"] > 5.0, f"the reused handle did not leak ({growth['reused']:.1f} MB): the control is void"
